"""Helpers shared by the robot tests."""

import mujoco
import numpy as np
import torch

from rl.robot import model as robot_model
from rl.robot.kinematics import DualArmKinematics


def random_joints(kin: DualArmKinematics, n: int, seed: int = 0) -> torch.Tensor:
    """``n`` joint vectors uniform within the joint limits, float64 ``[n, 12]``."""
    g = torch.Generator().manual_seed(seed)
    return kin.lower + (kin.upper - kin.lower) * torch.rand(n, 12, generator=g, dtype=torch.float64)


def mujoco_tool_poses(model: mujoco.MjModel, index: robot_model.RobotIndex, joints: np.ndarray):
    """MuJoCo's own tool site poses (world frame) for one 12D joint vector: ``[(pos, rot)] * 2``."""
    data = mujoco.MjData(model)
    data.qpos[index.qpos] = joints
    mujoco.mj_kinematics(model, data)
    return [(data.site_xpos[s].copy(), data.site_xmat[s].reshape(3, 3).copy()) for s in index.tool_sites]


def perturbed_model() -> mujoco.MjModel:
    """The robot with every code path of the chain exercised: general and negative hinge axes,
    joint anchors away from the body origin, rotated bodies, and a tilted camera."""
    spec = mujoco.MjSpec.from_file(str(robot_model.ROBOT_XML))
    spec.camera("top").alt.xyaxes = [0.98, 0.17, 0, -0.15, 0.9, 0.4]
    elbow = spec.joint("left_elbow_flex")
    elbow.axis, elbow.pos = [0.8, 0.3, -0.2], [0.01, -0.02, 0.03]
    spec.joint("left_wrist_roll").pos = [0.005, 0, 0.01]
    spec.joint("right_wrist_flex").axis = [-1, 0, 0]
    wrist = spec.body("left_wrist")
    wrist.alt.type, wrist.alt.euler = mujoco.mjtOrientation.mjORIENTATION_EULER, [0.3, -0.2, 0.5]
    spec.body("right_upper_arm").quat = [0.9, 0.1, 0.3, -0.2]
    return spec.compile()
