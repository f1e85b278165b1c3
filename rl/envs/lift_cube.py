"""``lift_cube``: the left arm grasps a cube of random size, mass and pose, and lifts it.

Success: the cube's centre rises ``LIFT_HEIGHT_M`` above its resting height. Failure: the cube
leaves the table. The grasp is real friction between the finger pads and the cube.
"""

from __future__ import annotations

import mujoco
import numpy as np

from rl.envs.sim import TaskSim, Variant
from rl.robot.model import HOME_JOINTS

LIFT_HEIGHT_M = 0.04
CUBE_REGION_X = (-0.21, -0.11)  # world, in front of the left arm
CUBE_REGION_Y = (-0.22, -0.14)
TABLE_HALF = (0.5, 0.4)
INERTIA_SCALE = 1.0


class LiftCubeSim(TaskSim):
    name = "lift_cube"
    max_steps = 120  # 4 s at 30 Hz: time for about two grasp attempts
    state_layout = (
        ("joints", 12),
        ("joint_velocities", 12),
        ("cube_pos", 3),
        ("cube_quat", 4),
        ("cube_half_size", 1),
        ("cube_minus_left_tool", 3),
        ("cube_pos_camera", 3),
        ("time", 1),
    )

    # (half size m, mass kg, friction). Unseen variants interleave and extend the seen sizes.
    _SEEN = [
        (0.012, 0.03, 1.0),
        (0.015, 0.05, 0.8),
        (0.018, 0.08, 1.0),
        (0.012, 0.08, 0.8),
        (0.015, 0.03, 1.0),
        (0.018, 0.05, 0.8),
    ]
    _UNSEEN = [(0.0135, 0.06, 0.9), (0.0165, 0.04, 0.7), (0.020, 0.10, 0.9), (0.011, 0.05, 1.1)]

    @classmethod
    def variants(cls, split: str) -> list[Variant]:
        return cls._variants_from_table(split, cls._SEEN, cls._UNSEEN, ("half_size", "mass", "friction"))

    def scene_xml(self, variant: Variant) -> str:
        h = variant.params["half_size"]
        return f"""
<worldbody>
  <body name="cube" pos="-0.16 -0.18 {h}">
    <freejoint name="cube"/>
    <geom name="cube" type="box" size="{h} {h} {h}" mass="{variant.params["mass"]}" contype="1" conaffinity="1"
          friction="{variant.params["friction"]} 0.01 0.001" condim="4" solref="0.01 1" rgba="0.8 0.2 0.2 1"/>
  </body>
</worldbody>"""

    def __init__(self, shaped_reward: bool = False):
        super().__init__(shaped_reward)
        self._geom = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, "cube")
        self._body = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "cube")
        jnt = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, "cube")
        self._qadr = int(self.model.jnt_qposadr[jnt])
        self._tool = int(self.index.tool_sites[0])
        from rl.robot.pose import camera_frame

        r_wc, self._cam_origin = camera_frame(self.model)
        self._r_cw = r_wc.T
        self._half = self.half_size  # the variant's half size, read by the batched hooks every step

    def _apply_variant_params(self, variant: Variant) -> None:
        # Size, mass and friction are model fields: writing them needs no recompile. Inertia of
        # a solid cube: m (2h)² / 6 about every axis.
        h, m = variant.params["half_size"], variant.params["mass"]
        self._half = float(h)
        self.model.geom_size[self._geom] = (h, h, h)
        self.model.geom_rbound[self._geom] = h * np.sqrt(3)
        self.model.geom_aabb[self._geom] = (0, 0, 0, h, h, h)
        self.model.geom_friction[self._geom, 0] = variant.params["friction"]
        self.model.body_mass[self._body] = m
        self.model.body_inertia[self._body] = INERTIA_SCALE * m * (2 * h) ** 2 / 6

    @property
    def half_size(self) -> float:
        return float(self.variant.params["half_size"])

    def _reset_task(self, rng: np.random.Generator) -> None:
        self.data.qpos[self.index.qpos] = HOME_JOINTS
        x, y = rng.uniform(*CUBE_REGION_X), rng.uniform(*CUBE_REGION_Y)
        yaw = rng.uniform(-np.pi / 4, np.pi / 4)
        self.data.qpos[self._qadr : self._qadr + 3] = (x, y, self.half_size)
        self.data.qpos[self._qadr + 3 : self._qadr + 7] = (np.cos(yaw / 2), 0, 0, np.sin(yaw / 2))

    def cube_pos(self) -> np.ndarray:
        return self.data.qpos[self._qadr : self._qadr + 3].copy()

    def cube_quat(self) -> np.ndarray:
        return self.data.qpos[self._qadr + 3 : self._qadr + 7].copy()

    def task_state(self) -> np.ndarray:
        a = self._qadr
        qpos = self.data.qpos
        pos = qpos[a : a + 3]
        # the cube also in the policy camera frame, the frame of the pose chunks
        cam = self._r_cw @ (pos - self._cam_origin)
        return np.concatenate([qpos[a : a + 7], (self.variant.params["half_size"],), pos - self.data.site_xpos[self._tool], cam])

    @classmethod
    def batch_state(cls, sims, qpos, qvel, site_xpos):
        s0 = sims[0]
        a, tool, r, o = s0._qadr, s0._tool, s0._r_cw, s0._cam_origin
        pos = qpos[:, a : a + 3]
        rel = pos - o
        # r @ rel row by row, as the same three products and two sums per entry as np.matmul's
        cam = np.stack([rel @ r[0], rel @ r[1], rel @ r[2]], -1)
        half = np.array([sim._half for sim in sims])
        t = np.array([sim.t for sim in sims], dtype=np.float64)
        return np.concatenate(
            [
                qpos[:, s0.index.qpos],
                qvel[:, s0.index.qvel],
                qpos[:, a : a + 7],
                half[:, None],
                pos - site_xpos[:, tool],
                cam,
                (t / cls.max_steps)[:, None],
            ],
            -1,
        )

    @classmethod
    def batch_outcome(cls, sims, qpos):
        a = sims[0]._qadr
        half = np.array([sim._half for sim in sims])
        x, y, z = qpos[:, a], qpos[:, a + 1], qpos[:, a + 2]
        success = z > half + LIFT_HEIGHT_M
        failure = (np.abs(x) > TABLE_HALF[0]) | (np.abs(y) > TABLE_HALF[1]) | (z < -0.02)
        return success, failure

    def is_success(self) -> bool:
        return float(self.data.qpos[self._qadr + 2]) > self.half_size + LIFT_HEIGHT_M

    def is_failure(self) -> bool:
        x, y, z = self.data.qpos[self._qadr : self._qadr + 3].tolist()
        return bool(abs(x) > TABLE_HALF[0] or abs(y) > TABLE_HALF[1] or z < -0.02)

    def shaped_term(self) -> float:
        reach = float(np.linalg.norm(self.cube_pos() - self.data.site_xpos[self._tool]))
        height = max(0.0, float(self.data.qpos[self._qadr + 2]) - self.half_size)
        return 0.01 * (-reach + 2.0 * height)
