"""The configs of ``rerank``'s commands: ``rerank-eval`` (:class:`EvaluateConfig`, its branched
and video settings), ``rerank-render``, ``rerank-demo`` and ``rerank-improve``; :func:`register`
stores them in Hydra's ConfigStore beside ``rl``'s (found through the ``chunk_rerank.schemas``
entry point, so that ``rl`` never imports ``rerank``).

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
from rl.data.ray_pool import Backend, RayConfig
from rl.envs.config import VariantSet, task_schema
from rl.policies.config import policy_schema



class Mode(StrEnum):
    online = "online"
    offline = "offline"
    branched = "branched"


class Stage(StrEnum):
    collect = "collect"
    train = "train"
    eval = "eval"


class DistilData(StrEnum):
    round = "round"
    all = "all"


@dataclass
class BranchedConfig:
    states: int = 50
    n: int = 16
    rollouts: int = 4
    min_candidate_spread: float = 5e-3
    common_noise: bool = False

    AT_LEAST: ClassVar[dict[str, int]] = {"states": 0, "n": 2, "rollouts": 1}


class Camera(StrEnum):
    top = "top"
    overview = "overview"


@dataclass
class VideoConfig:
    """How episode videos are rendered (:class:`rerank.videos.VideoSettings`); ``n``: in an
    evaluation, the reranked arm shown beside the base (``null``: the largest N)."""

    n: Optional[int] = None
    width: int = 256
    height: int = 256
    stride: int = 2
    cameras: List[Camera] = field(default_factory=lambda: [Camera.top, Camera.overview])
    fps: float = 15.0
    gif: bool = True
    gif_scale: float = 0.5
    shadows: bool = False
    traces: bool = True

    AT_LEAST: ClassVar[dict[str, int]] = {"n": 1, "width": 1, "height": 1, "stride": 1}


@dataclass
class EvaluateConfig:
    task: Any = MISSING
    policy: Any = MISSING
    critic_path: str = MISSING
    extra_critics: List[str] = field(default_factory=list)
    variants: VariantSet = VariantSet.unseen
    episodes: int = 200
    n: List[int] = field(default_factory=lambda: [2, 4, 8, 16, 32])
    oracle_samples: int = 16
    random_arm: bool = True
    mode_arm: bool = False
    mode_candidate_arm: bool = False
    online_extra_critics: bool = False
    modes: List[Mode] = field(default_factory=lambda: [Mode.online, Mode.offline, Mode.branched])
    branched: BranchedConfig = field(default_factory=BranchedConfig)
    selector: Any = "safe"
    extra_selectors: List[Any] = field(default_factory=list)  # more reranked-of-N arms, one per selector
    videos: int = 0
    video: VideoConfig = field(default_factory=VideoConfig)
    workers: int = 2
    envs_per_worker: int = 8
    backend: Backend = Backend.local
    ray: RayConfig = field(default_factory=RayConfig)
    replan_every: int = 8
    gamma: float = 0.99
    seed: int = 0
    out: Optional[str] = None
    progress: bool = True
    torch_threads: Any = "auto"  # auto | a positive integer (rl.threads.choose_threads)

    AT_LEAST: ClassVar[dict[str, int]] = {"episodes": 1, "n": 1, "oracle_samples": 1, "videos": 0, "workers": 1, "envs_per_worker": 1, "replan_every": 1}
    GROUPS: ClassVar[dict[str, Callable[[str], type]]] = {"task": task_schema, "policy": policy_schema}


@dataclass
class RenderConfig:
    dataset: str = MISSING
    episodes: List[int] = field(default_factory=lambda: [0])
    out: Optional[str] = None
    video: VideoConfig = field(default_factory=VideoConfig)

    AT_LEAST: ClassVar[dict[str, int]] = {"episodes": 0}


@dataclass
class DemoCollectConfig:
    episodes: int = 800

    AT_LEAST: ClassVar[dict[str, int]] = {"episodes": 1}


@dataclass
class DemoTrainConfig:
    critic: str = "mc"
    epochs: int = 50
    # Any, not Dict: a typed empty dict is a struct node, so train.overrides={epochs: 5} was refused
    overrides: Any = None

    AT_LEAST: ClassVar[dict[str, int]] = {"epochs": 0}


@dataclass
class DemoEvalConfig:
    episodes: int = 100
    n: List[int] = field(default_factory=lambda: [4, 16])
    oracle_samples: int = 4
    modes: List[Mode] = field(default_factory=lambda: [Mode.online, Mode.offline])

    AT_LEAST: ClassVar[dict[str, int]] = {"episodes": 1, "n": 1, "oracle_samples": 1}


@dataclass
class DemoConfig:
    task: Any = MISSING
    policy: Any = MISSING
    out: str = "outputs/demo"
    stages: List[Stage] = field(default_factory=lambda: [Stage.collect, Stage.train, Stage.eval])
    force: bool = False
    workers: int = 2
    envs_per_worker: int = 8
    backend: Backend = Backend.local
    ray: RayConfig = field(default_factory=RayConfig)
    seed: int = 0
    collect: DemoCollectConfig = field(default_factory=DemoCollectConfig)
    train: DemoTrainConfig = field(default_factory=DemoTrainConfig)
    eval: DemoEvalConfig = field(default_factory=DemoEvalConfig)

    AT_LEAST: ClassVar[dict[str, int]] = {"workers": 1, "envs_per_worker": 1}
    GROUPS: ClassVar[dict[str, Callable[[str], type]]] = {"task": task_schema, "policy": policy_schema}


@dataclass
class ImproveCollectConfig:
    envs_per_worker: int = 128
    shard_episodes: int = 32

    AT_LEAST: ClassVar[dict[str, int]] = {"envs_per_worker": 1, "shard_episodes": 1}


@dataclass
class ImproveDistilConfig(BCConfig):
    """How each round's base is fine-tuned (see :mod:`rerank.improve`): the BC rule, the data it
    reads (``round``: that round's collection, ``all``: every round's so far) and the training
    fields over the base checkpoint's architecture."""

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
    ``Dict`` field with a ``{}`` default is) refuses every key it does not already hold."""

    overrides: Any = None
    split_by: SplitBy = SplitBy.episode
    val_fraction: float = 0.2
    device: Optional[str] = None


@dataclass
class ImproveEvalConfig:
    episodes: int = 200
    envs_per_worker: int = 16
    oracle_samples: int = 1
    random_arm: bool = False
    seed: int = 0

    AT_LEAST: ClassVar[dict[str, int]] = {"episodes": 1, "envs_per_worker": 1, "oracle_samples": 1}


@dataclass
class ImproveConfig:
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
    seed: int = 0
    workers: int = 2
    backend: Backend = Backend.local
    ray: RayConfig = field(default_factory=RayConfig)
    gamma: float = 0.99
    replan_every: int = 8
    collect: ImproveCollectConfig = field(default_factory=ImproveCollectConfig)
    distil: ImproveDistilConfig = field(default_factory=ImproveDistilConfig)
    critic_fit: ImproveCriticConfig = field(default_factory=ImproveCriticConfig)
    eval: ImproveEvalConfig = field(default_factory=ImproveEvalConfig)
    progress: bool = True
    torch_threads: Any = "auto"  # auto | a positive integer (rl.threads.choose_threads)

    AT_LEAST: ClassVar[dict[str, int]] = {"rounds": 0, "episodes_per_round": 1, "n": 1, "workers": 1, "replan_every": 1}
    GROUPS: ClassVar[dict[str, Callable[[str], type]]] = {"task": task_schema}


#: rerank's command schemas, by their ConfigStore names (each ``configs/<command>.yaml`` names its own first)
COMMANDS: dict[str, type] = {"evaluate_schema": EvaluateConfig, "demo_schema": DemoConfig, "render_schema": RenderConfig,
                             "improve_schema": ImproveConfig}


def register() -> dict[str, type]:
    """rerank's command schemas, for :func:`rl.schemas.register` (the ``chunk_rerank.schemas`` entry point)."""
    return COMMANDS
