"""The configs of ``rerank``'s commands: ``rerank-eval`` (:class:`EvaluateConfig`, its branched
and video settings), ``rerank-render``, ``rerank-demo``, ``policy=reranked``, and
``rerank-improve``'s from :mod:`rerank.improve_config`; :func:`register`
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

from rl.data.run_config import PoolConfig, RolloutConfig, RunConfig
from rl.envs.config import VariantSet, task_schema
from rl.policies.config import policy_schema
from rerank.improve_config import ImproveConfig


@dataclass
class RerankedPolicyConfig:
    """``policy=reranked`` (:func:`rerank.policy.build_reranked`): a base policy config (typed by its
    ``name``), a critic (a ``critic.pt``, an SB3 agent's ``.zip``, or a registered scorer: ``random``,
    ``sb3_q``), N candidates and the selector. ``chunk_len`` is recorded, not used: the chunks are
    the base's. ``_target_`` lets Hydra's ``instantiate`` build it too.

    Attributes:
        _recursive_: ``false``: :func:`~rerank.policy.build_reranked` builds the base itself.
        base: the base policy's config, typed by its ``name`` (by default the task's scripted
            policy, ``noise: 1.0``, ``chunk_len: 16``).
        critic_path: a ``critic.pt`` written by ``rerank-train-critic``; an SB3 agent's ``.zip``,
            or ``sb3_q`` (the SB3 base's own Q nets) (required).
        n: candidates sampled per decision.
        selector: ``safe`` (the critic only where it is confidently better than the base's own
            draw), ``argmax``, ``softmax`` or ``lcb`` (:mod:`rerank.select`), or a mapping such as
            ``{name: lcb, kappa: 1.0}``.
        proposal: ``base`` (the base's samples) or ``prior`` (the latent critic's own plans; latent
            critic only).
        include_mode: the base's deterministic chunk joins the ``n`` samples as a candidate.
        record_candidates: every candidate chunk in the decision info (what episode videos draw).
    """

    name: str = "reranked"
    _target_: str = "rerank.policy.build_reranked"
    _recursive_: bool = False
    base: Any = field(default_factory=lambda: {"name": "scripted", "task_name": "${task.name}", "noise": 1.0, "chunk_len": 16})
    critic_path: str = MISSING
    n: int = 16
    selector: Any = "safe"
    proposal: str = "base"
    include_mode: bool = False
    record_candidates: bool = False
    chunk_len: int = 16

    AT_LEAST: ClassVar[dict[str, int]] = {"n": 1, "chunk_len": 1}


class Mode(StrEnum):
    online = "online"
    offline = "offline"
    branched = "branched"


class Stage(StrEnum):
    collect = "collect"
    train = "train"
    eval = "eval"


@dataclass
class BranchedConfig:
    """The branched evaluation's budget (ground truth by simulator branching, ``rerank-eval``'s ``branched``).

    Attributes:
        states: M saved held-out states.
        n: candidates per state.
        rollouts: R rollouts per candidate, the base policy continuing.
        min_candidate_spread: a state is drawn only where a candidate's tool path strays this far
            from another's (metres).
        common_noise: a state's candidates meet the same continuation noise in their ``r``-th
            rollout (common random numbers).
    """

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
    """How episode videos are rendered (:class:`rerank.videos.VideoSettings`).

    Attributes:
        n: in an evaluation, the reranked arm shown beside the base (``null``: the largest N).
        width, height: pixels per camera frame.
        stride: render every ``stride``-th control step (30 Hz / 2 = 15 fps).
        cameras: ``top`` (the task camera, the pose contract's frame) and ``overview`` (a free
            overview camera).
        fps: the videos' frame rate.
        gif: write a GIF beside the MP4.
        gif_scale: the GIF's size, as a fraction of the MP4's.
        shadows: render shadow maps (they cost ~90% of a software-rendered frame).
        traces: draw the chunks' traces at each decision (the executed chunk; in an evaluation the
            N candidates).
    """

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
class EvaluateConfig(RunConfig, PoolConfig, RolloutConfig):
    """``rerank-eval`` (``configs/evaluate.yaml``): offline (return prediction), branched (ground truth
    by simulator branching) and online (paired success of base / random-of-N / reranked-of-N /
    best-of-N oracle). ``seed``, ``progress``, ``torch_threads``: :class:`~rl.data.run_config.RunConfig`;
    ``workers``, ``backend``, ``ray``: :class:`~rl.data.run_config.PoolConfig`; ``gamma``,
    ``replan_every``: :class:`~rl.data.run_config.RolloutConfig`.

    Attributes:
        task: the task config (the ``task`` group; ``lift_cube``).
        policy: the base policy's config (the ``policy`` group; ``scripted``).
        critic_path: the ``critic.pt`` written by ``rerank-train-critic``, an SB3 agent's ``.zip``,
            or ``sb3_q`` (the SB3 base's own Q nets) (required).
        extra_critics: more checkpoints scored offline and branched on the same data.
        variants: ``seen`` or ``unseen`` variants.
        episodes: paired start states.
        n: the N of the random-of-N, reranked-of-N and best-of-N arms.
        oracle_samples: base episodes per start for best-of-N (pass@N needs N <= ``oracle_samples``).
        random_arm: random-of-N for every N.
        mode_arm: the base's deterministic chunk (its mode) as an arm.
        mode_candidate_arm: reranked-of-N with the base's mode among the candidates (N + 1 of them).
        online_extra_critics: reranked-of-N arms for every extra critic too (else they are scored
            offline only).
        modes: which of ``online``, ``offline`` and ``branched`` run.
        branched: the branched evaluation's budget (:class:`BranchedConfig`).
        selector: the reranked arms' selector: ``safe``, ``argmax``, ``softmax`` or ``lcb``
            (:mod:`rerank.select`), or a mapping such as ``{name: lcb, kappa: 1.0}``; ``safe`` is
            ``{name: safe, kappa: 1.0, mode_kappa: 4.0, margin: 0.0, gate: true}``.
        extra_selectors: one more reranked-of-N arm per selector and online critic, e.g.
            ``'[argmax,lcb,softmax]'`` (arms ``reranked/<name>``, ``reranked[<critic>]/<name>``).
        videos: episode videos of the first K paired episodes, base and reranked-of-N from the
            same start, as MP4, GIF and a frame strip in ``videos/`` (linked from report.html and
            report.md), the N candidates drawn at each decision; rendered after the episodes by
            replaying their recorded commands. ``0``: none.
        video: how the videos are rendered (:class:`VideoConfig`).
        envs_per_worker: simulations stepped together in each worker.
        out: the run folder; ``null``: the Hydra run folder.
    """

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
    extra_selectors: List[Any] = field(default_factory=list)
    videos: int = 0
    video: VideoConfig = field(default_factory=VideoConfig)
    envs_per_worker: int = 8
    out: Optional[str] = None

    AT_LEAST: ClassVar[dict[str, int]] = {"episodes": 1, "n": 1, "oracle_samples": 1, "videos": 0, "envs_per_worker": 1}
    GROUPS: ClassVar[dict[str, Callable[[str], type]]] = {"task": task_schema, "policy": policy_schema}


@dataclass
class RenderConfig:
    """``rerank-render`` (``configs/render.yaml``): render recorded episodes of a dataset by replaying
    their recorded joint commands (no policy needed).

    Attributes:
        dataset: a folder written by ``rerank-collect`` (required).
        episodes: the episode ids rendered.
        out: ``null``: ``<dataset>/videos``.
        video: how the videos are rendered (:class:`VideoConfig`; ``n`` is unused here).
    """

    dataset: str = MISSING
    episodes: List[int] = field(default_factory=lambda: [0])
    out: Optional[str] = None
    video: VideoConfig = field(default_factory=VideoConfig)

    AT_LEAST: ClassVar[dict[str, int]] = {"episodes": 0}


@dataclass
class DemoCollectConfig:
    """Attributes:
    episodes: scripted episodes collected, on seen variants.
    """

    episodes: int = 800

    AT_LEAST: ClassVar[dict[str, int]] = {"episodes": 1}


@dataclass
class DemoTrainConfig:
    """Attributes:
    critic: the critic trained (a ``critic`` group option: ``mc``, ``cql_latent``).
    epochs: its training epochs.
    overrides: critic fields, e.g. ``train.overrides={hidden_sizes: [64, 64]}``, over the critic
        config's (the task's frame and HL-Gauss by default).
    """

    critic: str = "mc"
    epochs: int = 50
    # Any, not Dict: a typed empty dict is a struct node, so train.overrides={epochs: 5} was refused
    overrides: Any = None

    AT_LEAST: ClassVar[dict[str, int]] = {"epochs": 0}


@dataclass
class DemoEvalConfig:
    """Attributes:
    episodes: paired start states, on unseen variants.
    n: the N of the random-of-N, reranked-of-N and best-of-N arms.
    oracle_samples: base episodes per start for best-of-N.
    modes: which of ``online``, ``offline`` and ``branched`` run.
    """

    episodes: int = 100
    n: List[int] = field(default_factory=lambda: [4, 16])
    oracle_samples: int = 4
    modes: List[Mode] = field(default_factory=lambda: [Mode.online, Mode.offline])

    AT_LEAST: ClassVar[dict[str, int]] = {"episodes": 1, "n": 1, "oracle_samples": 1}


@dataclass
class DemoConfig(PoolConfig):
    """``rerank-demo`` (``configs/demo.yaml``): collect, train a critic and evaluate it, each stage
    reading the previous stage's files. ``workers``, ``backend``, ``ray``:
    :class:`~rl.data.run_config.PoolConfig`.

    Attributes:
        task: the task config (the ``task`` group; ``lift_cube``).
        policy: the base policy's config (the ``policy`` group; ``scripted``).
        out: the demo's folder (``data/``, ``critic/``, ``eval/``).
        stages: which of ``collect``, ``train`` and ``eval`` run (any stage can be rerun alone).
        force: redo stages whose outputs exist.
        envs_per_worker: simulations stepped together in each worker (collection and evaluation).
        seed: the stages' seed.
        collect: the collection (:class:`DemoCollectConfig`).
        train: the critic's training (:class:`DemoTrainConfig`).
        eval: the evaluation (:class:`DemoEvalConfig`).
    """

    task: Any = MISSING
    policy: Any = MISSING
    out: str = "outputs/demo"
    stages: List[Stage] = field(default_factory=lambda: [Stage.collect, Stage.train, Stage.eval])
    force: bool = False
    envs_per_worker: int = 8
    seed: int = 0  # no RunConfig: the demo's stages show their own progress and choose their threads
    collect: DemoCollectConfig = field(default_factory=DemoCollectConfig)
    train: DemoTrainConfig = field(default_factory=DemoTrainConfig)
    eval: DemoEvalConfig = field(default_factory=DemoEvalConfig)

    AT_LEAST: ClassVar[dict[str, int]] = {"envs_per_worker": 1}
    GROUPS: ClassVar[dict[str, Callable[[str], type]]] = {"task": task_schema, "policy": policy_schema}


#: rerank's command schemas, by their ConfigStore names (each ``configs/<command>.yaml`` names its own first)
COMMANDS: dict[str, type] = {
    "evaluate_schema": EvaluateConfig,
    "demo_schema": DemoConfig,
    "render_schema": RenderConfig,
    "improve_schema": ImproveConfig,
}


def register() -> dict[str, type]:
    """rerank's command schemas, for :func:`rl.schemas.register` (the ``chunk_rerank.schemas`` entry point)."""
    return COMMANDS
