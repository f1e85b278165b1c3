"""The flow policy's hyperparameters (:class:`FlowConfig`), a Hydra structured config."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from enum import Enum, StrEnum
from typing import Any, Optional

from rl.frames import ChunkFrame


class Prediction(StrEnum):
    """What the network outputs: the clean chunk ``x_1`` (``sample``) or the velocity ``x_1 - x_0``."""

    sample = "sample"
    velocity = "velocity"


class TimeSampling(StrEnum):
    uniform = "uniform"
    logit_normal = "logit_normal"


@dataclass
class FlowConfig:
    """Hyperparameters of :func:`~rl.policies.flow.train.train_flow` and of sampling.

    Attributes:
        hidden: width of the residual blocks and of the observation encoder.
        blocks: residual FiLM blocks of the denoiser.
        time_dim: size of the sinusoidal embedding of the flow time ``t``.
        num_steps: Euler steps at sampling time.
        prediction: ``"sample"``: the network predicts the clean chunk and the velocity is
            ``(x_hat_1 - x_t) / (1 - t)``, so a chunk the data always repeats at a state comes out
            exactly, whatever the noise (the default: with velocity prediction, the committed
            grasps of the scripted lift policy came out with 1 cm of spurious spread, see
            docs/architecture.md); ``"velocity"``: rectified flow's ``v = x_1 - x_0``.
        chunk_frame, object_block: the frame of the generated chunk's positions (``absolute``,
            ``relative`` to the current tool, or relative to the ``object`` whose state block is
            ``object_block``); ``None``: the task's setting (``configs/task/<task>.yaml``).
        time_sampling: ``"uniform"`` ``t ~ U(0, 1)`` or ``"logit_normal"`` ``t = sigmoid(N(0, 1))``.
        temperature: the standard deviation of the sampling noise ``x_0`` (1 samples the learned
            distribution; below 1 nearer its modes; 0 is the policy's mode, deterministic).
        lr, weight_decay: AdamW; epochs, batch_size: passes and rows per step; grad_clip: max
            global gradient norm (``<= 0`` disables); ema: the largest decay of the weights'
            exponential moving average used for sampling, reached after a warm-up
            (``min(ema, (1 + k) / (10 + k))`` after ``k`` steps; ``0`` disables).
        seed: seeds initialisation, shuffling and the fixed validation noise.
        device: ``"auto"`` (CUDA when available), ``"cpu"`` or ``"cuda"``.
    """

    hidden: int = 256
    blocks: int = 2
    time_dim: int = 32
    num_steps: int = 10
    prediction: Prediction = Prediction.sample
    chunk_frame: Optional[ChunkFrame] = None
    object_block: Optional[str] = None
    time_sampling: TimeSampling = TimeSampling.uniform
    temperature: float = 1.0
    lr: float = 1e-3
    weight_decay: float = 1e-4
    epochs: int = 100
    batch_size: int = 256
    grad_clip: float = 1.0
    ema: float = 0.999
    seed: int = 0
    device: str = "auto"

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, Enum):
                setattr(self, f.name, value.value)
        self.validate()

    def validate(self) -> None:
        """Raise ``ValueError`` naming every field that is out of range."""
        problems = []
        for name in ("hidden", "blocks", "num_steps", "epochs", "batch_size"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                problems.append(f"{name} must be an integer >= 1, got {value!r}")
        if not isinstance(self.time_dim, int) or self.time_dim < 2 or self.time_dim % 2:
            problems.append(f"time_dim must be an even integer >= 2, got {self.time_dim!r}")
        for name, kind in (("prediction", Prediction), ("time_sampling", TimeSampling)):
            if getattr(self, name) not in [m.value for m in kind]:
                problems.append(f"{name} must be one of {[m.value for m in kind]}, got {getattr(self, name)!r}")
        if self.chunk_frame is not None and self.chunk_frame not in [m.value for m in ChunkFrame]:
            problems.append(f"chunk_frame must be one of {[m.value for m in ChunkFrame]} or null, got {self.chunk_frame!r}")
        if self.chunk_frame == "object" and not self.object_block:
            problems.append("chunk_frame='object' needs object_block: the state block holding the object's position")
        if not self.lr > 0:
            problems.append(f"lr must be > 0, got {self.lr!r}")
        if self.weight_decay < 0 or self.temperature < 0:
            problems.append(f"weight_decay and temperature must be >= 0, got {self.weight_decay!r}, {self.temperature!r}")
        if not 0.0 <= self.ema < 1.0:
            problems.append(f"ema must be in [0, 1), got {self.ema!r}")
        if problems:
            raise ValueError("invalid FlowConfig: " + "; ".join(problems))

    @classmethod
    def of(cls, cfg: FlowConfig | Mapping[str, Any]) -> FlowConfig:
        """A :class:`FlowConfig` itself: a ``FlowConfig`` as is; an instance of a subclass (the policy
        group's :class:`FlowPolicyConfig`, which adds ``name`` and ``checkpoint``)
        as a ``FlowConfig`` of its fields; a mapping through :meth:`from_mapping`."""
        if type(cfg) is cls:
            return cfg
        if isinstance(cfg, FlowConfig):
            return cls(**{f.name: getattr(cfg, f.name) for f in dataclasses.fields(cls)})
        return cls.from_mapping(cfg)

    @classmethod
    def from_mapping(cls, cfg: Mapping[str, Any]) -> FlowConfig:
        """Build from a dict or an OmegaConf node (``configs/policy/flow.yaml``); ``name`` and
        ``checkpoint`` (read by :func:`rl.policies.loading.load`) are ignored, any other key that
        is not a field is an error naming the valid ones."""
        if not isinstance(cfg, Mapping):
            from omegaconf import OmegaConf

            if not OmegaConf.is_config(cfg):
                raise TypeError(f"a flow config must be a mapping, got {type(cfg).__name__}")
            cfg = OmegaConf.to_container(cfg, resolve=True, enum_to_str=True)
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(cfg) - fields - {"name", "checkpoint"})
        if unknown:
            raise ValueError(f"unknown FlowConfig keys {unknown}; valid keys are {sorted(fields)}")
        return cls(**{k: v for k, v in cfg.items() if k in fields})


@dataclass
class FlowPolicyConfig(FlowConfig):
    """:class:`~rl.policies.flow.config.FlowConfig` (training and sampling) plus the checkpoint to load.

    Loading a checkpoint takes its trained fields from it; ``temperature`` and ``device`` given
    here apply (``temperature: 1.0`` unless set)."""

    name: str = "flow"
    checkpoint: Optional[str] = None
