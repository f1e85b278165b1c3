"""The config of ``rerank-train-critic`` (:class:`TrainCriticConfig`): which critic, on which data,
how the data is split, and the within-state estimate after training.

Torch-free, for the commands' front door.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, ClassVar, Optional

from omegaconf import MISSING

from rl.critics.config import WithinStateConfig, variant_schema
from rl.data.run_config import RunConfig


def critic_schema(name: str) -> type:
    """The schema of critic option ``name`` (a registered trainable critic: ``mc``, ``cql_latent``, ...);
    an unknown one is a ``ValueError`` naming those there are."""
    from rl.critics.registry import trained_critics

    if name not in trained_critics():
        raise ValueError(f"unknown critic {name!r}; the critic names are {', '.join(sorted(trained_critics()))}")
    return variant_schema(name)


class SplitBy(StrEnum):
    episode = "episode"
    variant = "variant"
    auto = "auto"


class Logger(StrEnum):
    csv = "csv"
    tensorboard = "tensorboard"
    wandb = "wandb"
    none = "none"


@dataclass
class TrainCriticConfig(RunConfig):
    """``rerank-train-critic`` (``configs/train_critic.yaml``): fit a critic on a collected dataset's
    decision table. ``seed`` (it overrides ``critic.seed``), ``progress``, ``torch_threads``:
    :class:`~rl.data.run_config.RunConfig`.

    Attributes:
        critic: the critic config (the ``critic`` group, ``configs/critic/<name>.yaml``; ``mc``).
        dataset: a dataset folder, or a list of folders of one task trained on together:
            ``'dataset=[data/a,data/b]'`` (rows keep their ``"source"``).
        split_by: ``episode``, ``variant`` or ``auto`` (``variant`` if the data has >= 4 variants,
            else ``episode``): what the validation split holds out.
        val_fraction: the fraction held out for validation.
        split_seed: seeds the validation split (apart from ``seed``, so seeds share one split).
        logger: ``csv``, ``tensorboard``, ``wandb`` or ``none`` (torchrl loggers).
        within_state: the within-state ranking estimate on held-out states after training
            (:class:`~rl.critics.config.WithinStateConfig`, :mod:`rl.critics.within_state`;
            ``within_state.states=0`` skips it), in ``metrics.json`` and the log; e.g.
            ``within_state.common_noise=true``: a state's candidates meet the same continuation
            noise (common random numbers).
        out: write ``critic.pt`` and ``metrics.json`` here instead of the Hydra run folder.
    """

    critic: Any = MISSING
    dataset: Any = MISSING
    split_by: SplitBy = SplitBy.episode
    val_fraction: float = 0.2
    split_seed: int = 0
    logger: Logger = Logger.csv
    within_state: WithinStateConfig = field(default_factory=WithinStateConfig)
    out: Optional[str] = None

    GROUPS: ClassVar[dict[str, Callable[[str], type]]] = {"critic": critic_schema}
