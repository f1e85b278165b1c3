"""Episode datasets on disk, decision-level rows, returns, splits.

The names load on first use (PEP 562): the config schemas import the torch-free
:mod:`rl.data.ray_pool` (its ``RayConfig``), which must not pull torch in through this package.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rl.data.dataset import EpisodeDataset, Split

_LAZY = {"EpisodeDataset": "rl.data.dataset", "Split": "rl.data.dataset"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["EpisodeDataset", "Split"]
