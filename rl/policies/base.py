"""The base-policy interface every proposer of action chunks implements."""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

import torch
from tensordict import TensorDictBase


@runtime_checkable
class ChunkPolicy(Protocol):
    """Anything that proposes action chunks: scripted, flow-matching, SB3, a VLA, a reranker.

    ``sample(obs, n)`` takes a TensorDict of batch size ``[B]`` holding at least the keys in
    :mod:`rl.keys` (``("observation", "state")``, ``("observation", "pose")``,
    ``("observation", "joints")``) and returns ``n`` independent chunk samples per batch
    element, a float32 tensor ``[B, n, T, D]``. For the robot tasks ``D = 16`` (camera-frame
    pose targets, absolute, see :mod:`rl.robot.pose`); for a raw gymnasium environment ``D`` is
    the action dimension and ``T = 1``.
    """

    chunk_len: int
    action_dim: int

    def sample(self, obs: TensorDictBase, n: int) -> torch.Tensor: ...

    def reset(self, batch_size: int) -> None:
        """Forget any per-episode state (called at episode start). Stateless policies ignore it."""
        ...


def all_finite(x: torch.Tensor) -> bool:
    """Whether every element of ``x`` is finite, in one reduction in the usual case: a sum is
    finite only if no element is NaN or infinite; a finite input whose sum overflows goes on to
    the exact element-wise check."""
    return math.isfinite(float(x.sum())) or bool(torch.isfinite(x).all())
