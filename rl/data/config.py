"""The configs of the data commands: ``rerank-collect`` (:class:`CollectConfig`) and
``rerank-train-policy`` (:class:`TrainPolicyConfig`, with its behaviour-cloning rule :class:`BCConfig`).

Torch-free, for the commands' front door.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, ClassVar, Optional

from omegaconf import MISSING

from rl.data.ray_pool import Backend, RayConfig
from rl.envs.config import VariantSet, task_schema
from rl.policies.config import policy_schema



class WorkerStart(StrEnum):
    auto = "auto"
    fork = "fork"
    spawn = "spawn"


@dataclass
class CollectConfig:
    task: Any = MISSING
    policy: Any = MISSING
    episodes: int = 200
    workers: int = 2
    envs_per_worker: int = 256
    align_decisions: bool = True
    variant_set: VariantSet = VariantSet.seen
    out: str = "data/${task.name}_${policy.name}"
    seed: int = 0
    gamma: float = 0.99
    replan_every: int = 8
    shard_episodes: int = 32
    overwrite: bool = False
    progress: bool = True
    torch_threads: Any = "auto"  # auto | a positive integer (rl.threads.choose_threads)
    worker_start: WorkerStart = WorkerStart.auto
    backend: Backend = Backend.local
    ray: RayConfig = field(default_factory=RayConfig)

    AT_LEAST: ClassVar[dict[str, int]] = {"episodes": 1, "workers": 1, "envs_per_worker": 1, "replan_every": 1, "shard_episodes": 1}
    GROUPS: ClassVar[dict[str, Callable[[str], type]]] = {"task": task_schema, "policy": policy_schema}


class BCRows(StrEnum):
    steps = "steps"
    decisions = "decisions"


class BCFilter(StrEnum):
    all = "all"
    success = "success"
    top_fraction = "top_fraction"


class BCWeighting(StrEnum):
    none = "none"
    exp_return = "exp_return"


@dataclass
class BCConfig:
    """Which episodes behaviour cloning imitates and how much each counts (:class:`rl.data.imitation.BCRule`)."""

    filter: BCFilter = BCFilter.all
    top_fraction: float = 0.5
    weighting: BCWeighting = BCWeighting.none
    beta: float = 10.0


@dataclass
class TrainPolicyConfig:
    policy: Any = MISSING
    dataset: Any = MISSING  # a dataset folder, or a list of folders of one task
    seed: int = 0
    val_fraction: float = 0.1
    success_only: bool = False
    bc: BCConfig = field(default_factory=BCConfig)
    init: Optional[str] = None
    rows: BCRows = BCRows.decisions
    progress: bool = True
    torch_threads: Any = "auto"  # auto | a positive integer (rl.threads.choose_threads)
    out: Optional[str] = None

    GROUPS: ClassVar[dict[str, Callable[[str], type]]] = {"policy": policy_schema}
