"""The base-policy interface every proposer of action chunks implements."""

from __future__ import annotations

import math
from typing import Any, Protocol, runtime_checkable

import torch
from tensordict import TensorDictBase

from rl import keys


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


class ModePolicy:
    """A policy's deterministic arm: every draw is ``base.mode(obs)`` (its most likely chunk:
    a flow's zero-noise sample, an SB3 agent's ``predict(deterministic=True)``, the scripted
    policy's noise-free plan)."""

    def __init__(self, base: Any) -> None:
        if not callable(getattr(base, "mode", None)):
            raise TypeError(f"{type(base).__name__} has no mode(obs): it cannot give a deterministic arm")
        self.base = base
        self.chunk_len, self.action_dim = base.chunk_len, base.action_dim
        self.reads_sim_state = bool(getattr(base, "reads_sim_state", False))

    def reset(self, batch_size: int) -> None:
        self.base.reset(batch_size)

    def sample(self, obs: TensorDictBase, n: int) -> torch.Tensor:
        chunk = self.base.mode(obs)  # [B, 1, T, D]
        return chunk.expand(chunk.shape[0], n, *chunk.shape[2:]).clone()

    def mode(self, obs: TensorDictBase) -> torch.Tensor:
        return self.base.mode(obs)


def noise_free_sample(policy: Any, obs: TensorDictBase) -> torch.Tensor:
    """``policy.sample(obs, 1)`` with its ``noise`` std set to 0 for the call: the mode of a policy
    whose only randomness is that noise (the scripted policies, a controller run ahead)."""
    noise, policy.noise = policy.noise, 0.0
    try:
        return policy.sample(obs, 1)
    finally:
        policy.noise = noise


def policy_input(rows: TensorDictBase, policy: Any) -> TensorDictBase:
    """What a policy is handed of recorded decision rows: the observation, plus the saved
    ``"sim_state"`` for a policy that plans from the simulator (``reads_sim_state``)."""
    if getattr(policy, "reads_sim_state", False):
        return rows.select(keys.OBS, keys.SIM_STATE)
    return rows.select(keys.OBS)


def all_finite(x: torch.Tensor) -> bool:
    """Whether every element of ``x`` is finite, in one reduction in the usual case: a sum is
    finite only if no element is NaN or infinite; a finite input whose sum overflows goes on to
    the exact element-wise check."""
    return math.isfinite(float(x.sum())) or bool(torch.isfinite(x).all())


def require_observation(obs: Any, who: str) -> TensorDictBase:
    """``obs`` if it is a TensorDict observation, else a ``TypeError`` that says how to make one.

    Policies and critics take the TensorDict an env returns (``("observation", "state")`` and, for
    the robot tasks, ``"pose"`` and ``"joints"``), not a bare array.
    """
    if isinstance(obs, TensorDictBase):
        return obs
    kind = type(obs).__module__.split(".")[0] + "." + type(obs).__name__
    raise TypeError(
        f"{who} takes a TensorDict observation of batch [B] holding {keys.STATE} (the TensorDict an env "
        f"returns), got {kind}; wrap an array as TensorDict({{'observation': {{'state': torch.as_tensor(x)}}}}, "
        "batch_size=[B]), or use RerankedPolicy.predict for SB3-style numpy observations"
    )
