"""The dual-arm robot model: where its MJCF lives, its joint names, and how tasks extend it."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

ASSET_DIR = Path(__file__).parent / "assets"
ROBOT_XML = ASSET_DIR / "dual_so101.xml"

ARMS: tuple[str, str] = ("left", "right")
ARM_JOINTS: tuple[str, ...] = (
    "shoulder_pan",
    "shoulder_lift",
    "elbow_flex",
    "wrist_flex",
    "wrist_roll",
)
GRIPPER_JOINT = "gripper"
JOINT_NAMES: tuple[str, ...] = tuple(f"{arm}_{j}" for arm in ARMS for j in (*ARM_JOINTS, GRIPPER_JOINT))
"""The 12D joint vector's order: left arm (5 joints + gripper), then right arm."""

TOOL_SITES: tuple[str, str] = ("left_tool", "right_tool")
CAMERA_NAME = "top"


def scene_xml(extra: str = "", model_name: str = "task") -> str:
    """An MJCF string of the robot plus task-specific elements.

    ``extra`` holds whole MJCF sections (``<worldbody>…</worldbody>``, ``<asset>…``,
    ``<equality>…``); MuJoCo merges repeated sections, so tasks never edit the robot file.
    """
    return f'<mujoco model="{model_name}">\n  <include file="{ROBOT_XML.as_posix()}"/>\n{extra}\n</mujoco>\n'


def load_model(extra: str = "", model_name: str = "task") -> mujoco.MjModel:
    """Compile the robot scene, with optional task elements (see :func:`scene_xml`)."""
    return mujoco.MjModel.from_xml_string(scene_xml(extra, model_name))


@dataclass(frozen=True)
class RobotIndex:
    """Addresses of the 12D joint vector inside a compiled model's ``qpos``, ``qvel`` and ``ctrl``."""

    qpos: np.ndarray  # [12] int
    qvel: np.ndarray  # [12] int
    ctrl: np.ndarray  # [12] int
    lower: np.ndarray  # [12] joint lower limits
    upper: np.ndarray  # [12] joint upper limits
    tool_sites: np.ndarray  # [2] site ids
    camera: int

    @classmethod
    def from_model(cls, model: mujoco.MjModel) -> "RobotIndex":
        jids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n) for n in JOINT_NAMES]
        aids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, n) for n in JOINT_NAMES]
        if min(jids) < 0 or min(aids) < 0:
            raise ValueError(f"model lacks some robot joints/actuators {JOINT_NAMES}")
        sites = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, n) for n in TOOL_SITES]
        cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA_NAME)
        return cls(
            qpos=np.array([model.jnt_qposadr[j] for j in jids]),
            qvel=np.array([model.jnt_dofadr[j] for j in jids]),
            ctrl=np.array(aids),
            lower=model.jnt_range[jids, 0].copy(),
            upper=model.jnt_range[jids, 1].copy(),
            tool_sites=np.array(sites),
            camera=cam,
        )


HOME_JOINTS = np.array([0.0, -0.0942, 0.021, -1.4976, 0.0, 0.035] * 2)
"""Both tools 12 cm above the table, 14 cm in front of their bases, pointing down, grippers open."""
