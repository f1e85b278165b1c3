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

from rl.critics.config import VARIANTS, WithinStateConfig


def critic_schema(name: str) -> type:
    """The schema of critic option ``name`` (``mc``, ``cql_latent``); an unknown one is a ``ValueError``."""
    if name not in VARIANTS:
        raise ValueError(f"unknown critic {name!r}; the critic names are {', '.join(sorted(VARIANTS))}")
    return VARIANTS[name]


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
class TrainCriticConfig:
    critic: Any = MISSING
    dataset: Any = MISSING  # a dataset folder, or a list of folders of one task trained on together
    seed: int = 0
    split_by: SplitBy = SplitBy.episode
    val_fraction: float = 0.2
    split_seed: int = 0
    logger: Logger = Logger.csv
    progress: bool = True
    # the within-state ranking estimate on held-out states (rl.critics.within_state)
    within_state: WithinStateConfig = field(default_factory=WithinStateConfig)
    torch_threads: Any = "auto"  # auto | a positive integer (rl.threads.choose_threads)
    out: Optional[str] = None

    GROUPS: ClassVar[dict[str, Callable[[str], type]]] = {"critic": critic_schema}
