"""Conditional flow-matching chunk policy, by concern: its configuration, network, pose-chunk
helpers, the policy with its checkpoint, and behaviour-cloning training (LeRobot keeps
``configuration``, ``modeling`` and training apart the same way).

Every name loads on first use (PEP 562): :mod:`rl.policies.flow.config` is torch-free and the
config schemas import it, which must not pull the network in through this package.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rl.policies.flow.chunks import canonicalize_pose_chunk, mean_pairwise_distance
    from rl.policies.flow.config import FlowConfig
    from rl.policies.flow.policy import FlowChunkPolicy
    from rl.policies.flow.train import train_flow

_LAZY = {
    "canonicalize_pose_chunk": "rl.policies.flow.chunks",
    "mean_pairwise_distance": "rl.policies.flow.chunks",
    "FlowConfig": "rl.policies.flow.config",
    "FlowChunkPolicy": "rl.policies.flow.policy",
    "train_flow": "rl.policies.flow.train",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["FlowChunkPolicy", "FlowConfig", "canonicalize_pose_chunk", "mean_pairwise_distance", "train_flow"]
