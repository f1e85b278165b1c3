"""Offline critics ``Q(s, chunk)`` that score candidate action chunks.

Two variants behind one protocol (:class:`~rl.critics.base.Critic`):

* :class:`MCCritic` (``name="mc"``): a vectorised ensemble regressing Monte Carlo returns
  (squared error or the HL-Gauss histogram loss).
* :class:`LatentPlanCritic` (``name="cql_latent"``): a TACO-RL-style plan VAE and a twin CQL(H)
  critic over its latent plans, which can also :meth:`~LatentPlanCritic.propose` chunks.

Train with :func:`train_critic`, save with ``critic.save(path, dataset_hash=...)``, read back
with :func:`load`.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import torch

    from rl.critics.base import Critic
    from rl.critics.config import CQLLatentConfig, CriticConfig, MCConfig
    from rl.critics.latent import LatentPlanCritic
    from rl.critics.mc import MCCritic
    from rl.critics.offline import OfflineCritic
    from rl.critics.train import build_critic, train_critic
    from rl.policies.layout import ObsLayout

# Every name but load() loads on first use (PEP 562): the config schemas import the torch-free
# rl.critics.config, which must not pull torch and the networks in through this package.
_LAZY = {
    "Critic": "rl.critics.base", "CQLLatentConfig": "rl.critics.config", "CriticConfig": "rl.critics.config",
    "MCConfig": "rl.critics.config", "LatentPlanCritic": "rl.critics.latent", "MCCritic": "rl.critics.mc",
    "OfflineCritic": "rl.critics.offline", "CHECKPOINT_KIND": "rl.critics.offline",
    "CHECKPOINT_VERSION": "rl.critics.offline", "CRITIC_CLASSES": "rl.critics.train",
    "build_critic": "rl.critics.train", "train_critic": "rl.critics.train", "ObsLayout": "rl.policies.layout",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def load(
    path: str | os.PathLike[str],
    expect_layout: Mapping[str, Any] | ObsLayout | None = None,
    *,
    map_location: str | torch.device = "cpu",
) -> OfflineCritic:
    """Read a checkpoint written by ``critic.save`` and return the right critic class, in eval mode;
    a ``.zip`` is an off-policy SB3 agent whose Q networks score (:class:`~rl.critics.sb3_q.SB3QCritic`).

    ``expect_layout`` (any subset of the :class:`ObsLayout` fields, e.g.
    ``{"task": "lift_cube", "state_dim": 30, "chunk_len": 16}``) is compared with the saved layout;
    a ``ValueError`` names every field that differs, saved vs expected.
    """
    from rl import checkpoint
    from rl.critics.offline import CHECKPOINT_KIND, CHECKPOINT_VERSION
    from rl.critics.train import CRITIC_CLASSES
    from rl.policies.layout import ObsLayout

    if os.fspath(path).lower().endswith(".zip"):  # an SB3 agent: its own Q networks (rl.critics.sb3_q)
        from rl.critics.sb3_q import SB3QCritic

        return SB3QCritic.load(path)
    ckpt = checkpoint.read(path, CHECKPOINT_KIND, CHECKPOINT_VERSION, map_location=map_location)
    name = ckpt.get("critic")
    if name not in CRITIC_CLASSES:
        raise ValueError(f"{os.fspath(path)}: unknown critic {name!r}; known: {sorted(CRITIC_CLASSES)}")
    if expect_layout is not None:
        ObsLayout.from_dict(ckpt["obs_layout"]).check(expect_layout, what=f"checkpoint {os.fspath(path)}")
    return CRITIC_CLASSES[name].from_checkpoint(ckpt)


__all__ = [
    "Critic",
    "CQLLatentConfig",
    "CriticConfig",
    "MCConfig",
    "LatentPlanCritic",
    "MCCritic",
    "ObsLayout",
    "OfflineCritic",
    "build_critic",
    "load",
    "train_critic",
]
