"""What the scripted policies share: the camera frame, the noise, chunk assembly, state blocks.

Each scripted policy is a Markov phase machine read off the observation; this module holds the
parts that do not depend on the task (see :mod:`rl.policies.scripted` for the tasks' machines).
"""

from __future__ import annotations

import mujoco
import torch
from tensordict import TensorDictBase

from rl import keys
from rl.policies.base import noise_free_sample, require_observation
from rl.policies.noise import RowNoise, row_seeds
from rl.robot import model as robot_model
from rl.robot.pose import camera_frame, camera_to_world_position, make_pose_continuous, tool_down_rotation, world_pose_to_camera


def state_block(task_cls, state: torch.Tensor, name: str) -> torch.Tensor:
    """The block ``name`` of a task's flat state ``[..., S]`` (its ``state_layout`` names the blocks)."""
    start = 0
    for block, size in task_cls.state_layout:
        if block == name:
            return state[..., start : start + size]
        start += size
    raise KeyError(f"{task_cls.name} state has no block {name!r}")


class ScriptedBase:
    """Shared machinery: camera frame, generator, chunk assembly."""

    task_name: str
    action_dim = 16

    def __init__(self, noise: float = 1.0, chunk_len: int = 16, seed: int = 0, speed: float = 0.006):
        if noise < 0:
            raise ValueError(f"noise must be >= 0, got {noise}")
        self.noise = float(noise)
        self.chunk_len = int(chunk_len)
        self.speed = float(speed)
        self.generator = torch.Generator().manual_seed(seed)
        model = mujoco.MjModel.from_xml_path(str(robot_model.ROBOT_XML))
        self.r_wc, self.o_wc = camera_frame(model, robot_model.CAMERA_NAME)

    def reset(self, batch_size: int) -> None:  # stateless
        pass

    def seed(self, seed: int) -> None:
        self.generator.manual_seed(seed)

    def mode(self, obs: TensorDictBase) -> torch.Tensor:
        """The noise-free plan (what ``noise=0`` samples): ``[B, 1, T, 16]``."""
        return noise_free_sample(self, obs)

    def _noise(self, obs: TensorDictBase) -> RowNoise:
        """This call's draws: per row from the observation's ``"noise_seed"``, else from
        :attr:`generator` (see :mod:`rl.policies.noise`)."""
        return RowNoise(obs.batch_size[0], row_seeds(obs), self.generator)

    def _assemble(self, obs: TensorDictBase, left_pos_w, left_yaw, left_grip, right_pose16=None) -> torch.Tensor:
        """World-frame left-arm trajectories ``[B,n,T,·]`` to camera-frame 16D chunks ``[B,n,T,16]``.

        The right arm holds its current pose unless a trajectory is given.
        """
        pos_c, quat_c = world_pose_to_camera(self.r_wc, self.o_wc, left_pos_w, tool_down_rotation(left_yaw))
        left = torch.cat([pos_c, quat_c, left_grip[..., None]], -1)
        pose = obs[keys.POSE].to(torch.float64)  # [B,16]
        if right_pose16 is None:
            right_pose16 = pose[:, None, None, 8:].expand(*left.shape[:-1], 8)
        chunk = torch.cat([left, right_pose16], -1)
        chunk = make_pose_continuous(chunk, dim=-2, reference=pose[:, None, :].expand(-1, chunk.shape[1], -1))
        return chunk.to(torch.float32)

    def _tool_world(self, obs: TensorDictBase, arm: int = 0) -> torch.Tensor:
        pose = obs[keys.POSE].to(torch.float64)
        return camera_to_world_position(self.r_wc, self.o_wc, pose[:, 8 * arm : 8 * arm + 3])

    @staticmethod
    def _check_obs(obs: TensorDictBase, state_dim: int) -> None:
        require_observation(obs, "a scripted policy's sample")
        for key in (keys.STATE, keys.POSE):
            if key not in obs.keys(include_nested=True):
                raise ValueError(f"scripted policy needs observation key {key}")
        s = obs[keys.STATE]
        if s.shape[-1] != state_dim:
            raise ValueError(f"state has {s.shape[-1]} values, this task's layout has {state_dim}")
        if not torch.isfinite(s).all() or not torch.isfinite(obs[keys.POSE]).all():
            raise ValueError("observation contains NaN or inf")
