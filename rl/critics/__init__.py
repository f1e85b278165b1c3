"""Offline critics ``Q(s, chunk)`` that score candidate action chunks.

Two trained variants (registered by name in :data:`rl.critics.registry.CRITICS`, where another
package adds its own) behind one protocol (:class:`~rl.critics.base.Critic`):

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
    "Critic": "rl.critics.base",
    "CQLLatentConfig": "rl.critics.config",
    "CriticConfig": "rl.critics.config",
    "MCConfig": "rl.critics.config",
    "LatentPlanCritic": "rl.critics.latent",
    "MCCritic": "rl.critics.mc",
    "OfflineCritic": "rl.critics.offline",
    "CHECKPOINT_KIND": "rl.critics.offline",
    "CHECKPOINT_VERSION": "rl.critics.offline",
    "CRITICS": "rl.critics.registry",
    "build_critic": "rl.critics.train",
    "train_critic": "rl.critics.train",
    "ObsLayout": "rl.policies.layout",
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
    from rl.critics.registry import CRITICS, file_part
    from rl.policies.layout import ObsLayout

    own_format = file_part(os.fspath(path))
    if own_format is not None:  # a file of another format that names its critic by suffix (an SB3 agent's .zip)
        return own_format.load(path)
    ckpt = checkpoint.read(path, CHECKPOINT_KIND, CHECKPOINT_VERSION, map_location=map_location)
    name = ckpt.get("critic")
    if not isinstance(name, str) or name not in CRITICS or CRITICS.get(name).load_ref is None:
        known = sorted(p.name for p in CRITICS if p.config is not None and p.load_ref is not None)
        raise ValueError(f"{os.fspath(path)}: unknown critic {name!r}; known: {known}")
    if expect_layout is not None:
        ObsLayout.from_dict(ckpt["obs_layout"]).check(expect_layout, what=f"checkpoint {os.fspath(path)}")
    return CRITICS.get(name).load(ckpt)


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
