"""Shared fixtures for the robot tests: one compiled model, FK and DIK per session (real MuJoCo)."""

import mujoco
import pytest

from rl.robot import model as robot_model
from rl.robot.dik import DifferentialIK
from rl.robot.kinematics import DualArmKinematics


@pytest.fixture(scope="session")
def mj_model() -> mujoco.MjModel:
    return robot_model.load_model()


@pytest.fixture(scope="session")
def index(mj_model) -> robot_model.RobotIndex:
    return robot_model.RobotIndex.from_model(mj_model)


@pytest.fixture(scope="session")
def kin(mj_model) -> DualArmKinematics:
    return DualArmKinematics(mj_model)


@pytest.fixture(scope="session")
def ik(kin) -> DifferentialIK:
    return DifferentialIK(kin)
