"""Base chunk policies: scripted, flow matching, SB3 adapter; ``load`` builds any of them.

Every name loads on first use (PEP 562), so that importing a torch-free submodule such as
:mod:`rl.frames` or :mod:`rl.policies.flow.config` (what the config schemas need) does
not import torch and tensordict through this package.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rl.policies.base import ChunkPolicy
    from rl.policies.loading import load

_LAZY = {
    "ChunkPolicy": "rl.policies.base",
    "load": "rl.policies.loading",
    "FlowChunkPolicy": "rl.policies.flow",
    "FlowConfig": "rl.policies.flow",
    "train_flow": "rl.policies.flow",
    "mean_pairwise_distance": "rl.policies.flow",
    "SB3ChunkPolicy": "rl.policies.sb3",
    "make_scripted": "rl.policies.scripted",
}


def __getattr__(name: str) -> Any:  # keep `import rl.policies` cheap: torch, SB3 and the flow net load on first use
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["ChunkPolicy", "load", *[k for k in _LAZY if k not in ("ChunkPolicy", "load")]]
