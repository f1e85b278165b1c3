"""Base chunk policies: scripted, flow matching, SB3 adapter; ``load`` builds any of them."""

from rl.policies.base import ChunkPolicy
from rl.policies.loading import load

_LAZY = {
    "FlowChunkPolicy": "rl.policies.flow", "FlowConfig": "rl.policies.flow", "train_flow": "rl.policies.flow",
    "mean_pairwise_distance": "rl.policies.flow", "SB3ChunkPolicy": "rl.policies.sb3", "make_scripted": "rl.policies.scripted",
}


def __getattr__(name):  # keep `import rl.policies` cheap: SB3 and the flow net load on first use
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(name)


__all__ = ["ChunkPolicy", "load", *_LAZY]
