"""``reach``: the left arm moves its tool to a random target point. Tiny and fast, for tests."""

from __future__ import annotations

import numpy as np

from rl.envs.sim import TaskSim, Variant
from rl.robot.model import HOME_JOINTS

REACH_TOLERANCE_M = 0.02


class ReachSim(TaskSim):
    """Success once the left tool is within 2 cm of the target. Variants differ in target region."""

    name = "reach"
    max_steps = 90
    state_layout = (("joints", 12), ("joint_velocities", 12), ("target", 3), ("tool_to_target", 3), ("time", 1))

    _SEEN = [(-0.20, -0.20), (-0.12, -0.16), (-0.18, -0.13)]
    _UNSEEN = [(-0.14, -0.22), (-0.21, -0.15)]

    @classmethod
    def variants(cls, split: str) -> list[Variant]:
        if split == "seen":
            return [Variant(i, "seen", {"cx": x, "cy": y}) for i, (x, y) in enumerate(cls._SEEN)]
        if split == "unseen":
            return [Variant(10 + i, "unseen", {"cx": x, "cy": y}) for i, (x, y) in enumerate(cls._UNSEEN)]
        raise ValueError(f"variant split must be 'seen' or 'unseen', got {split!r}")

    def scene_xml(self, variant: Variant) -> str:
        return '<worldbody><site name="target" pos="-0.15 0 0.1" size="0.01" rgba="0 1 0 0.6"/></worldbody>'

    def __init__(self, shaped_reward: bool = False):
        super().__init__(shaped_reward)
        import mujoco

        self._site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "target")
        self._tool = int(self.index.tool_sites[0])
        self.target = np.zeros(3)

    def _reset_task(self, rng: np.random.Generator) -> None:
        p = self.variant.params
        self.target = np.array([p["cx"] + rng.uniform(-0.03, 0.03), p["cy"] + rng.uniform(-0.03, 0.03), rng.uniform(0.04, 0.12)])
        self.model.site_pos[self._site] = self.target
        self.data.qpos[self.index.qpos] = HOME_JOINTS

    def task_state(self) -> np.ndarray:
        tool = self.data.site_xpos[self._tool]
        return np.concatenate([self.target, self.target - tool])

    def is_success(self) -> bool:
        return float(np.linalg.norm(self.data.site_xpos[self._tool] - self.target)) < REACH_TOLERANCE_M

    def shaped_term(self) -> float:
        return -0.01 * float(np.linalg.norm(self.data.site_xpos[self._tool] - self.target))

    def task_extra_state(self) -> np.ndarray:
        return self.target.copy()

    def set_task_extra_state(self, extra: np.ndarray) -> None:
        self.target = extra.copy()
        self.model.site_pos[self._site] = self.target
