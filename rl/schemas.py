"""Structured-config schemas of every command and config group, registered with Hydra's ConfigStore.

Each YAML file in ``configs/`` names its schema first in its defaults list (``collect_schema``,
``task/robot_schema``, ``critic/mc_schema``, ...), so composing a command's config checks every
key and value against these dataclasses: an unknown key or a value outside a choice
(``critic.loss=hl_guass``, ``variant_set=unsen``) fails before anything runs, with the valid
choices in the message. The YAML files hold each command's settings; these dataclasses hold the
types, the choices and the defaults the YAML does not override. The critics' schemas are their
own config dataclasses (:mod:`rl.critics.config`).

What types cannot say, :func:`check` checks on the composed config: no key the schema lacks
(``+key=`` adds one otherwise) and no size below its bound (:data:`AT_LEAST`: ``episodes=0``).
This module imports only torch-free modules, so that a command answers ``--help`` or a config
error without loading the stack (:mod:`rl.cli`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Any, List, Optional

from omegaconf import MISSING

# only torch-free modules: composing and checking a config must not load the stack (rl.cli)
from rl.critics.config import CQLLatentConfig, MCConfig, WithinStateConfig
from rl.data.ray_pool import RayConfig
from rl.policies.flow.config import FlowConfig
from rl.policies.frames import ChunkFrame


class VariantSet(str, Enum):
    seen = "seen"
    unseen = "unseen"


class WorkerStart(str, Enum):
    auto = "auto"
    fork = "fork"
    spawn = "spawn"


class Backend(str, Enum):
    local = "local"
    ray = "ray"


class SplitBy(str, Enum):
    episode = "episode"
    variant = "variant"
    auto = "auto"


class GymSuccess(str, Enum):
    auto = "auto"
    info = "info"
    terminated = "terminated"
    none = "none"


class SB3Algo(str, Enum):
    ppo = "ppo"
    a2c = "a2c"
    sac = "sac"
    td3 = "td3"


class Mode(str, Enum):
    online = "online"
    offline = "offline"
    branched = "branched"


class Stage(str, Enum):
    collect = "collect"
    train = "train"
    eval = "eval"


class BCRows(str, Enum):
    steps = "steps"
    decisions = "decisions"


class DataFormat(str, Enum):
    lerobot = "lerobot"
    minari = "minari"


class MinariDataFormat(str, Enum):
    arrow = "arrow"
    parquet = "parquet"
    hdf5 = "hdf5"


class BCFilter(str, Enum):
    all = "all"
    success = "success"
    top_fraction = "top_fraction"


class BCWeighting(str, Enum):
    none = "none"
    exp_return = "exp_return"


class DistilData(str, Enum):
    round = "round"
    all = "all"


class Logger(str, Enum):
    csv = "csv"
    tensorboard = "tensorboard"
    wandb = "wandb"
    none = "none"


# ----------------------------------------------------------------------------- groups
@dataclass
class RobotTaskConfig:
    """A MuJoCo task of :mod:`rl.envs` (``configs/task/<name>.yaml``).

    ``chunk_frame`` / ``object_block``: the frame in which this task's chunk positions are
    learnable, used by critics and learned policies whose own setting is ``null``.
    """

    name: str = MISSING
    shaped_reward: bool = False
    chunk_frame: Optional[ChunkFrame] = None
    object_block: Optional[str] = None


@dataclass
class GymTaskConfig:
    """Any gymnasium environment (``configs/task/gym.yaml``, :mod:`rl.envs.gym_env`)."""

    name: str = "gym"
    id: str = MISSING
    max_episode_steps: Optional[int] = None
    success: GymSuccess = GymSuccess.auto
    shaped_reward: bool = False


@dataclass
class MetaWorldTaskConfig:
    """A Meta-World v3 task (``configs/task/metaworld.yaml``, :mod:`rl.envs.metaworld`): seen goals are
    MT1's training goals, unseen goals a second set drawn as ML1 draws its test goals."""

    name: str = "metaworld"
    id: str = MISSING
    max_episode_steps: Optional[int] = None  # null: Meta-World's 500
    terminate_on_success: bool = True
    shaped_reward: bool = False


@dataclass
class ScriptedPolicyConfig:
    name: str = "scripted"
    _target_: str = "rl.policies.scripted.make_scripted"
    task_name: str = "${task.name}"
    noise: float = 1.0
    chunk_len: int = 16
    # Meta-World's experts (rl.policies.lookahead): the task id, and how many steps a noise draw is held
    task_id: Optional[str] = "${oc.select:task.id,null}"
    noise_hold: int = 1


@dataclass
class FlowPolicyConfig(FlowConfig):
    """:class:`~rl.policies.flow.config.FlowConfig` (training and sampling) plus the checkpoint to load.

    Loading a checkpoint takes its trained fields from it; ``temperature`` and ``device`` given
    here apply (``temperature: 1.0`` unless set)."""

    name: str = "flow"
    checkpoint: Optional[str] = None


@dataclass
class SB3PolicyConfig:
    name: str = "sb3"
    path: str = MISSING
    algo: Optional[SB3Algo] = None
    td3_noise_std: float = 0.1
    device: str = "cpu"


@dataclass
class RerankedPolicyConfig:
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


# ----------------------------------------------------------------------------- commands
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


@dataclass
class BranchedConfig:
    states: int = 50
    n: int = 16
    rollouts: int = 4
    min_candidate_spread: float = 5e-3
    common_noise: bool = False


class Camera(str, Enum):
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


@dataclass
class LeRobotExportConfig:
    """LeRobot v3.0 options of ``rerank-export format=lerobot`` (:mod:`rl.data.formats.lerobot`)."""

    fps: Optional[int] = None  # null: the task's control rate (robot tasks 30 Hz; gym: the env's render_fps)
    robot_type: Optional[str] = None  # null: dual_so101_sim for the robot tasks, none for gym tasks
    task: Optional[str] = None  # the task string of meta/tasks.parquet; null: the dataset's task name
    data_files_size_in_mb: float = 100  # LeRobot's default; a new data file past this many MB of columns
    chunks_size: int = 1000


@dataclass
class MinariExportConfig:
    """Minari options of ``rerank-export format=minari`` (:mod:`rl.data.formats.minari`)."""

    dataset_id: Optional[str] = None  # null: chunk-rerank/<dataset folder name>-v0
    data_format: MinariDataFormat = MinariDataFormat.arrow
    author: Optional[str] = None
    author_email: Optional[str] = None
    code_permalink: Optional[str] = None
    description: Optional[str] = None


@dataclass
class ExportConfig:
    dataset: str = MISSING
    format: DataFormat = MISSING
    out: Optional[str] = None  # lerobot: the dataset folder; minari: the datasets root (null: Minari's own)
    overwrite: bool = False
    side_data: bool = True
    lerobot: LeRobotExportConfig = field(default_factory=LeRobotExportConfig)
    minari: MinariExportConfig = field(default_factory=MinariExportConfig)


@dataclass
class ImportConfig:
    format: DataFormat = MISSING
    path: str = MISSING  # lerobot: the dataset folder; minari: the dataset folder or a dataset id
    out: str = MISSING
    overwrite: bool = False
    task: Optional[str] = None
    gamma: Optional[float] = None
    chunk_len: Optional[int] = None
    replan_every: Optional[int] = None
    shard_episodes: int = 32


@dataclass
class RenderConfig:
    dataset: str = MISSING
    episodes: List[int] = field(default_factory=lambda: [0])
    out: Optional[str] = None
    video: VideoConfig = field(default_factory=VideoConfig)


@dataclass
class DemoCollectConfig:
    episodes: int = 800


@dataclass
class DemoTrainConfig:
    critic: str = "mc"
    epochs: int = 50
    # Any, not Dict: a typed empty dict is a struct node, so train.overrides={epochs: 5} was refused
    overrides: Any = None


@dataclass
class DemoEvalConfig:
    episodes: int = 100
    n: List[int] = field(default_factory=lambda: [4, 16])
    oracle_samples: int = 4
    modes: List[Mode] = field(default_factory=lambda: [Mode.online, Mode.offline])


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


@dataclass
class ImproveCollectConfig:
    envs_per_worker: int = 128
    shard_episodes: int = 32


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


# ----------------------------------------------------------------------------- bounds
#: The least value of each integer size, by schema class (a subclass inherits its bases' bounds;
#: a list's every item is checked; ``None`` passes: an optional size left unset). :func:`check`
#: applies them when a command composes its config, so ``episodes=0`` or ``n=[0]`` fails before
#: any work instead of writing an empty dataset or failing after the base episodes ran. Where 0
#: means "none" or "off" the bound is 0 (``rounds``: round 0 only; ``videos``; ``within_state.states``
#: and ``branched.states``: no within-state estimate). A ranking of candidates needs two of them.
#: The critics' and the flow policy's own fields are checked by their config classes' ``validate``.
AT_LEAST: dict[type, dict[str, int]] = {
    GymTaskConfig: {"max_episode_steps": 1},
    MetaWorldTaskConfig: {"max_episode_steps": 1},
    ScriptedPolicyConfig: {"chunk_len": 1, "noise_hold": 1},
    RerankedPolicyConfig: {"n": 1, "chunk_len": 1},
    RayConfig: {"num_cpus": 1, "memory_per_worker_mb": 1, "max_retries": 0},
    WithinStateConfig: {"states": 0, "n": 2, "rollouts": 1, "envs": 1},
    CollectConfig: {"episodes": 1, "workers": 1, "envs_per_worker": 1, "replan_every": 1, "shard_episodes": 1},
    BranchedConfig: {"states": 0, "n": 2, "rollouts": 1},
    VideoConfig: {"n": 1, "width": 1, "height": 1, "stride": 1},
    EvaluateConfig: {"episodes": 1, "n": 1, "oracle_samples": 1, "videos": 0, "workers": 1, "envs_per_worker": 1,
                     "replan_every": 1},
    LeRobotExportConfig: {"fps": 1, "chunks_size": 1},
    ImportConfig: {"chunk_len": 1, "replan_every": 1, "shard_episodes": 1},
    RenderConfig: {"episodes": 0},  # episode indices
    DemoCollectConfig: {"episodes": 1},
    DemoTrainConfig: {"epochs": 0},
    DemoEvalConfig: {"episodes": 1, "n": 1, "oracle_samples": 1},
    DemoConfig: {"workers": 1, "envs_per_worker": 1},
    ImproveCollectConfig: {"envs_per_worker": 1, "shard_episodes": 1},
    ImproveDistilConfig: {"epochs": 1, "batch_size": 1},  # the flow's own bounds (FlowConfig.validate)
    ImproveEvalConfig: {"episodes": 1, "envs_per_worker": 1, "oracle_samples": 1},
    ImproveConfig: {"rounds": 0, "episodes_per_round": 1, "n": 1, "workers": 1, "replan_every": 1},
}


def bounds_of(schema: type) -> dict[str, int]:
    """The :data:`AT_LEAST` bounds of ``schema``, its bases' included (the subclass's win)."""
    out: dict[str, int] = {}
    for cls in reversed(schema.__mro__):
        out.update(AT_LEAST.get(cls, {}))
    return out


def check(cfg: Any, prefix: str = "") -> None:
    """Check a composed config (an OmegaConf ``DictConfig``) for what its types cannot say; a
    ``ValueError`` names the first problem.

    * a key its schema does not know: Hydra's ``+key=value`` adds one even to a structured
      config (it opens the node for the addition), so ``+episods=10`` would otherwise run with
      the default ``episodes``; it is refused like the typo ``episods=10``, with a close match.
      Nodes that are plain dicts (``ray.resources_per_worker``, ``train.overrides``) take any key.
    * a size below its bound (:data:`AT_LEAST`): ``episodes must be >= 1, got 0``.
    """
    from dataclasses import fields, is_dataclass

    from omegaconf import DictConfig, ListConfig, OmegaConf

    schema = OmegaConf.get_type(cfg)
    if isinstance(schema, type) and is_dataclass(schema):
        known = [f.name for f in fields(schema)]
        present = set(cfg.keys())  # (`in` is False for a mandatory ??? value; keys() holds it)
        for key in cfg.keys():
            if key not in known:
                raise ValueError(unknown_key(str(key), known, prefix))
        for name in known:  # ~key deletes one: the command would fail on it later, in the middle of its work
            if name not in present:
                raise ValueError(f"{prefix}{name} cannot be removed (~{prefix}{name}): the command reads it; set it instead")
        for name, low in bounds_of(schema).items():
            if OmegaConf.is_missing(cfg, name) or cfg[name] is None:
                continue
            value = cfg[name]
            items = list(enumerate(value)) if isinstance(value, ListConfig) else [(None, value)]
            for i, item in items:
                if isinstance(item, int) and not isinstance(item, bool) and item < low:
                    where = f"{prefix}{name}" + (f"[{i}]" if i is not None else "")
                    raise ValueError(f"{where} must be >= {low}, got {item}")
    for key in cfg.keys():
        if not OmegaConf.is_missing(cfg, key) and isinstance(cfg[key], DictConfig):
            check(cfg[key], f"{prefix}{key}.")


def unknown_key(key: str, known: list[str], prefix: str = "") -> str:
    """The one-line message for a key ``prefix + key`` its node does not hold: a close match, else the valid keys."""
    from rl.suggest import did_you_mean

    hint = did_you_mean(key, known, prefix)
    if hint:
        return f"unknown key '{prefix}{key}': {hint}"
    if not known:  # a plain dict left empty (train.overrides: {}): a key is added to it with +
        return f"unknown key '{prefix}{key}': {prefix.rstrip('.') or 'the config'} holds no keys; add one with '+{prefix}{key}=...'"
    where = f" of {prefix.rstrip('.')}" if prefix else ""
    return f"unknown key '{prefix}{key}'; the valid keys{where} are {', '.join(sorted(known))}"


GROUPS: dict[str, dict[str, type]] = {
    "task": {"robot_schema": RobotTaskConfig, "gym_schema": GymTaskConfig, "metaworld_schema": MetaWorldTaskConfig},
    "policy": {"scripted_schema": ScriptedPolicyConfig, "flow_schema": FlowPolicyConfig, "sb3_schema": SB3PolicyConfig,
               "reranked_schema": RerankedPolicyConfig},
    "critic": {"mc_schema": MCConfig, "cql_latent_schema": CQLLatentConfig},
}
COMMANDS: dict[str, type] = {"collect_schema": CollectConfig, "train_critic_schema": TrainCriticConfig,
                             "train_policy_schema": TrainPolicyConfig, "evaluate_schema": EvaluateConfig,
                             "demo_schema": DemoConfig, "export_schema": ExportConfig, "import_schema": ImportConfig,
                             "render_schema": RenderConfig,
                             "improve_schema": ImproveConfig}


def is_schema_option(name: str) -> bool:
    """Whether ``name`` is one of these schemas' entries in a config group (``task/robot_schema``):
    an implementation detail of the defaults lists, never an option to offer a user."""
    return name.endswith("_schema")


def _check_bounds_table() -> None:
    """Every bound names a field of its schema (a renamed field must not drop its check silently)."""
    from dataclasses import fields

    for schema, bounds in AT_LEAST.items():
        missing = sorted(set(bounds) - {f.name for f in fields(schema)})
        if missing:
            raise RuntimeError(f"rl.schemas.AT_LEAST names {missing}, which {schema.__name__} has no field for")


_registered = False


def register() -> None:
    """Store every schema in Hydra's ConfigStore (idempotent: the second call does nothing)."""
    global _registered
    if _registered:  # a module of several commands (rerank.commands) registers once
        return
    from hydra.core.config_store import ConfigStore

    _check_bounds_table()

    cs = ConfigStore.instance()
    for group, nodes in GROUPS.items():
        for name, node in nodes.items():
            cs.store(group=group, name=name, node=node)
    for name, node in COMMANDS.items():
        cs.store(name=name, node=node)
    _registered = True
