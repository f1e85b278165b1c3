"""The schema of ``rerank-improve`` (:class:`ImproveConfig`, its collect, distil, critic and eval
settings), beside :mod:`rerank.config`'s, which registers it.

Torch-free, for the commands' front door.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, ClassVar, List, Optional

from omegaconf import MISSING

from rl.critics.train_config import SplitBy
from rl.data.config import BCConfig, BCFilter, BCRows
from rl.data.run_config import PoolConfig, RolloutConfig, RunConfig
from rl.envs.config import task_schema


class DistilData(StrEnum):
    round = "round"
    all = "all"


@dataclass
class ImproveCollectConfig:
    """Attributes:
    envs_per_worker: simulations stepped together in each worker of a round's collection.
    shard_episodes: whole episodes committed per shard.
    """

    envs_per_worker: int = 128
    shard_episodes: int = 32

    AT_LEAST: ClassVar[dict[str, int]] = {"envs_per_worker": 1, "shard_episodes": 1}


@dataclass
class ImproveDistilConfig(BCConfig):
    """How each round's base is fine-tuned (see :mod:`rerank.improve`): the BC rule, the data it
    reads (``round``: that round's collection, ``all``: every round's so far) and the training
    fields over the base checkpoint's architecture (its architecture, frame and normalisers kept).

    Attributes:
        filter, top_fraction, weighting, beta: the BC rule (:class:`~rl.data.config.BCConfig`);
            here ``filter`` is ``success`` unless set (filtered BC).
        data: ``round``: that round's collection; ``all``: every round's collection so far.
        rows: ``decisions`` or ``steps`` (:class:`~rl.data.config.TrainPolicyConfig`).
        epochs, lr, batch_size, weight_decay, grad_clip, ema, val_fraction, device: the
            fine-tuning's (:class:`~rl.policies.flow.config.FlowConfig`; ``val_fraction``: the
            episodes held out for validation).
    """

    filter: BCFilter = BCFilter.success
    data: DistilData = DistilData.round
    rows: BCRows = BCRows.decisions
    epochs: int = 50
    lr: float = 3e-4
    batch_size: int = 256
    weight_decay: float = 1e-4
    grad_clip: float = 1.0
    ema: float = 0.999
    val_fraction: float = 0.1
    device: str = "auto"

    AT_LEAST: ClassVar[dict[str, int]] = {"epochs": 1, "batch_size": 1}


@dataclass
class ImproveCriticConfig:
    """How each round's critic is retrained. ``overrides``: critic fields over the round-0 critic's
    own config (``critic_fit.overrides={epochs: 30}``), checked against that critic's schema before
    anything runs (:func:`rerank.improve.check_inputs`). Typed ``Any`` with ``None`` for "none":
    Hydra merges a ``{...}`` override into an existing dict node, and a struct dict node (what a
    ``Dict`` field with a ``{}`` default is) refuses every key it does not already hold.

    Attributes:
        overrides: critic fields over the round-0 critic's config, e.g.
            ``critic_fit.overrides={epochs: 30}``; ``null``: none.
        split_by: what the validation split holds out (``episode``, ``variant`` or ``auto``).
        val_fraction: the fraction held out for validation.
        device: the critic's device; ``null``: the round-0 critic's own.
    """

    overrides: Any = None
    split_by: SplitBy = SplitBy.episode
    val_fraction: float = 0.2
    device: Optional[str] = None


@dataclass
class ImproveEvalConfig:
    """Every round's evaluation, on the same unseen starts (paired with round 0 by episode).

    Attributes:
        episodes: paired start states.
        envs_per_worker: simulations stepped together in each worker.
        oracle_samples: ``> 1`` adds the best-of-N oracle arm (pass@N over that many base replicates).
        random_arm: add the random-of-N arm.
        seed: the evaluation's seed, the same every round (so episode ``e`` starts from the same state).
    """

    episodes: int = 200
    envs_per_worker: int = 16
    oracle_samples: int = 1
    random_arm: bool = False
    seed: int = 0

    AT_LEAST: ClassVar[dict[str, int]] = {"episodes": 1, "envs_per_worker": 1, "oracle_samples": 1}


@dataclass
class ImproveConfig(RunConfig, PoolConfig, RolloutConfig):
    """``rerank-improve`` (``configs/improve.yaml``): self-improvement by expert iteration
    (:mod:`rerank.improve`). ``progress``, ``torch_threads``: :class:`~rl.data.run_config.RunConfig`;
    ``workers``, ``backend``, ``ray``: :class:`~rl.data.run_config.PoolConfig`; ``gamma``,
    ``replan_every``: :class:`~rl.data.run_config.RolloutConfig`.

    Attributes:
        task: the task config (the ``task`` group; ``lift_cube``).
        base: round 0's base: a flow ``policy.pt`` (``rerank-train-policy``) (required).
        critic_path: round 0's critic: a ``critic.pt`` (``rerank-train-critic``) trained on the
            base's own rollouts (required).
        initial_data: the datasets that critic was trained on: kept in every critic retraining.
        out: the run folder (a rerun with the same ``out`` resumes).
        rounds: improvement rounds after round 0 (raise it on a finished run to continue it).
        episodes_per_round: reranked episodes collected per round (seen variants).
        n: candidates per decision of the reranked policy (collection and evaluation).
        selector: ``safe``, ``argmax``, ``softmax`` or ``lcb`` (:mod:`rerank.select`), or a mapping
            such as ``{name: safe, kappa: 1.0}``.
        temperature: the flow's sampling temperature; ``null``: the checkpoint's.
        seed: round ``k`` collects with ``seed + 1000 k`` and fine-tunes and retrains with ``seed + k``.
        collect: each round's collection (:class:`ImproveCollectConfig`).
        distil: the base's fine-tuning (:class:`ImproveDistilConfig`).
        critic_fit: the critic retrained from scratch with the initial critic's own config
            (:class:`ImproveCriticConfig`).
        eval: every round's evaluation (:class:`ImproveEvalConfig`).
    """

    task: Any = MISSING
    base: str = MISSING
    critic_path: str = MISSING
    initial_data: List[str] = field(default_factory=list)
    out: str = "outputs/improve/${task.name}"
    rounds: int = 3
    episodes_per_round: int = 1000
    n: int = 16
    selector: Any = "safe"
    temperature: Optional[float] = None
    collect: ImproveCollectConfig = field(default_factory=ImproveCollectConfig)
    distil: ImproveDistilConfig = field(default_factory=ImproveDistilConfig)
    critic_fit: ImproveCriticConfig = field(default_factory=ImproveCriticConfig)
    eval: ImproveEvalConfig = field(default_factory=ImproveEvalConfig)

    AT_LEAST: ClassVar[dict[str, int]] = {"rounds": 0, "episodes_per_round": 1, "n": 1}
    GROUPS: ClassVar[dict[str, Callable[[str], type]]] = {"task": task_schema}
