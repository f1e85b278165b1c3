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

from rl.data.run_config import PoolConfig, RolloutConfig, RunConfig
from rl.envs.config import VariantSet, task_schema
from rl.policies.config import policy_schema


class WorkerStart(StrEnum):
    auto = "auto"
    fork = "fork"
    spawn = "spawn"


@dataclass
class CollectConfig(RunConfig, PoolConfig, RolloutConfig):
    """``rerank-collect`` (``configs/collect.yaml``): run a base policy on a task and record
    rewarded episodes. ``seed``, ``progress``, ``torch_threads``: :class:`~rl.data.run_config.RunConfig`;
    ``workers`` (parallel processes; worker 0 runs in the collector's own process), ``backend``,
    ``ray``: :class:`~rl.data.run_config.PoolConfig`; ``gamma``, ``replan_every``:
    :class:`~rl.data.run_config.RolloutConfig`.

    Attributes:
        task: the task config (the ``task`` group, ``configs/task/<name>.yaml``; ``lift_cube``).
        policy: the base policy's config (the ``policy`` group; ``scripted``).
        episodes: episodes collected.
        envs_per_worker: simulations stepped together inside one env step. Each step has a fixed
            cost of several ms (the policy call, DIK's iterations, torchrl) whatever the batch,
            next to ~0.25 ms of physics per simulation (lift_cube), so a large batch is what lets
            a worker keep up with its physics: on lift_cube 8 -> 128 envs raised collector
            throughput about 2x; 128 -> 256 raised physics' share of a worker's wall time from
            ~0.74 to ~0.78 (issue #16; 512: ~0.79, for twice the episodes a kill can lose), its
            own mj_step staying at ~0.94 of a hot single simulator's. Slots with no episode left
            cost no physics. Lower it for very few episodes or memory-heavy tasks.
        align_decisions: start a slot's next episode only at the next multiple of
            ``replan_every``, so that all slots decide together: one policy call per
            ``replan_every`` steps instead of about one per step for scattered subsets (a slot
            idles ``replan_every / 2`` steps per episode on average, without physics).
        variant_set: ``seen`` or ``unseen`` variants.
        out: the dataset folder (``data/<task>_<policy>`` by default).
        shard_episodes: whole episodes committed per shard. Writing a shard costs ~1 ms per table
            column whatever its size, so small shards cost the collector ~10%; a kill loses the
            episodes in flight (up to ``envs_per_worker`` per worker) and the uncommitted ones, so
            32 adds little to that.
        overwrite: a different config in an existing folder is an error unless ``true``.
        worker_start: ``auto``, ``fork`` or ``spawn``. ``auto`` forks on Linux when each worker
            gets 1 torch thread: a spawned worker spends 3-4 s importing torch and torchrl before
            its first step, a forked one starts at once.
    """

    task: Any = MISSING
    policy: Any = MISSING
    episodes: int = 200
    envs_per_worker: int = 256
    align_decisions: bool = True
    variant_set: VariantSet = VariantSet.seen
    out: str = "data/${task.name}_${policy.name}"
    shard_episodes: int = 32
    overwrite: bool = False
    worker_start: WorkerStart = WorkerStart.auto

    AT_LEAST: ClassVar[dict[str, int]] = {"episodes": 1, "envs_per_worker": 1, "shard_episodes": 1}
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
    """Which episodes behaviour cloning imitates and how much each counts (:class:`rl.data.imitation.BCRule`).

    Attributes:
        filter: ``all``, ``success`` or ``top_fraction`` (the ``top_fraction`` of episodes by
            discounted return).
        top_fraction: the fraction of episodes ``filter=top_fraction`` keeps.
        weighting: ``none`` or ``exp_return``: episode weight ``exp(beta * (R - max R))``,
            normalised to mean 1.
        beta: how sharply ``exp_return`` favours the episodes of higher return.
    """

    filter: BCFilter = BCFilter.all
    top_fraction: float = 0.5
    weighting: BCWeighting = BCWeighting.none
    beta: float = 10.0


@dataclass
class TrainPolicyConfig(RunConfig):
    """``rerank-train-policy`` (``configs/train_policy.yaml``): behaviour-clone a flow-matching chunk
    policy on a collected dataset. ``seed`` (over the policy's own ``seed``), ``progress``,
    ``torch_threads``: :class:`~rl.data.run_config.RunConfig`.

    Attributes:
        policy: the policy config (the ``policy`` group; ``flow``): its network and training fields.
        dataset: a dataset folder, or a list of folders of one task: ``'dataset=[data/a,data/b]'``.
        val_fraction: the episodes held out for validation.
        success_only: filtered BC: train on the successful episodes only (the same as
            ``bc.filter=success``).
        bc: which episodes are imitated and how much each counts (:class:`BCConfig`,
            :mod:`rl.data.imitation`).
        init: a flow ``policy.pt`` to fine-tune (its architecture, frame and normalisers) instead
            of a new one.
        rows: ``decisions``: the chunks the data's policy sampled; ``steps``: windows of executed
            targets at every step.
        out: write ``policy.pt`` and ``metrics.json`` here instead of the Hydra run folder.
    """

    policy: Any = MISSING
    dataset: Any = MISSING
    val_fraction: float = 0.1
    success_only: bool = False
    bc: BCConfig = field(default_factory=BCConfig)
    init: Optional[str] = None
    rows: BCRows = BCRows.decisions
    out: Optional[str] = None

    GROUPS: ClassVar[dict[str, Callable[[str], type]]] = {"policy": policy_schema}
