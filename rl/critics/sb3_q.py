"""An off-policy Stable-Baselines3 agent's own Q networks as a critic of one-step chunks.

SAC and TD3 learn twin ``Q_i(s, a)`` on actions in their ``[-1, 1]`` scale. For a gymnasium task
(chunk length 1) a candidate chunk ``[1, A]`` is one action in the env's units, so

.. math::

    \\text{mean}(s, a) = \\min_i Q_i(s, \\mathrm{scale}(a)), \\qquad
    \\text{std}(s, a) = \\tfrac12 \\lvert Q_1 - Q_2 \\rvert

(the min is what the agent bootstraps with; the spread stands in for an ensemble's std, so the
``lcb`` selector can use it). The agent's values are its own discounted returns, on its own
scale: rerank with them, do not compare them with an MC critic's.
"""

from __future__ import annotations

import os
from typing import Any

import torch
from tensordict import TensorDictBase

from rl.policies.layout import ObsLayout
from rl.policies.sb3 import SB3ChunkPolicy, detect_algo


class SB3QCritic:
    """``score(obs, chunks [B, n, 1, A]) -> (mean, std) [B, n]`` from a SAC / TD3 agent's critics."""

    name = "sb3_q"

    def __init__(self, model: Any) -> None:
        policy = model if isinstance(model, SB3ChunkPolicy) else SB3ChunkPolicy(model)
        if policy.kind not in ("sac", "td3"):
            raise ValueError(f"critic=sb3_q needs an off-policy agent with Q networks (SAC or TD3), got {policy.algo}")
        self.agent = policy
        self.dataset_hash = ""
        obs_dim = int(torch.tensor(policy.obs_shape).prod())
        self.layout = ObsLayout(
            task="unknown", state_dim=obs_dim, chunk_len=1, action_dim=policy.action_dim, has_pose=False, has_joints=False
        )
        self.state_dim = obs_dim

    @classmethod
    def load(cls, zip_path: str | os.PathLike[str]) -> SB3QCritic:
        algo = detect_algo(zip_path)
        return cls(SB3ChunkPolicy.load(zip_path, algo))

    @torch.no_grad()
    def score(self, obs: TensorDictBase, chunks: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if not isinstance(chunks, torch.Tensor) or chunks.dim() != 4 or chunks.shape[2] != 1:
            raise ValueError(f"sb3_q scores one-step chunks [B, n, 1, A], got {getattr(chunks, 'shape', type(chunks))}")
        x, _ = self.agent.read_obs(obs)
        b, n = chunks.shape[:2]
        actions = self.agent.scale(chunks[:, :, 0].reshape(b * n, -1).to(x.device, torch.float32))
        qs = torch.cat(self.agent.policy.critic(x.repeat_interleave(n, 0), actions), dim=-1)  # [B*n, n_critics]
        mean = qs.min(-1).values.reshape(b, n)
        std = (0.5 * (qs.max(-1).values - qs.min(-1).values)).reshape(b, n)
        return mean.cpu(), std.cpu()


def base_q_critic(base: Any, seed: int) -> SB3QCritic:
    """The ``sb3_q`` scorer (:mod:`rl.critics.registry`): the SB3 base policy's own Q networks (``seed`` unused: no draws)."""
    return SB3QCritic(base)
