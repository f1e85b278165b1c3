"""The flow policy's hyperparameters (:class:`FlowConfig`): primitives only, so Hydra can build it."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

TARGET_FRAMES = ("absolute", "delta")
TIME_SAMPLINGS = ("uniform", "logit_normal")


@dataclass
class FlowConfig:
    """Hyperparameters of :func:`train_flow` (primitives only, so Hydra can build it).

    Attributes:
        hidden: width of the velocity MLP and of the observation encoder.
        depth: number of hidden layers of width ``hidden`` in the velocity MLP.
        time_dim: size of the sinusoidal embedding of ``t``.
        num_steps: Euler steps used by :meth:`FlowChunkPolicy.sample`.
        target_frame: ``"absolute"`` or ``"delta"`` (positions relative to the current pose).
        time_sampling: ``"uniform"`` (``t ~ U(0,1)``) or ``"logit_normal"``.
        lr, weight_decay: AdamW settings.
        epochs, batch_size: passes over the training set and rows per gradient step.
        grad_clip: max global gradient norm (``<= 0`` disables clipping).
        seed: seeds initialisation, shuffling and the fixed validation noise.
        device: ``"auto"`` (CUDA when available, else CPU), or any torch device string.
    """

    hidden: int = 256
    depth: int = 3
    time_dim: int = 32
    num_steps: int = 10
    target_frame: str = "absolute"
    time_sampling: str = "uniform"
    lr: float = 3e-4
    weight_decay: float = 1e-4
    epochs: int = 50
    batch_size: int = 256
    grad_clip: float = 1.0
    seed: int = 0
    device: str = "auto"

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise ``ValueError`` naming every field that is out of range."""
        problems = []
        for name in ("hidden", "depth", "num_steps", "epochs", "batch_size"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                problems.append(f"{name} must be an integer >= 1, got {value!r}")
        if not isinstance(self.time_dim, int) or self.time_dim < 2 or self.time_dim % 2:
            problems.append(f"time_dim must be an even integer >= 2, got {self.time_dim!r}")
        if self.target_frame not in TARGET_FRAMES:
            problems.append(f"target_frame must be one of {TARGET_FRAMES}, got {self.target_frame!r}")
        if self.time_sampling not in TIME_SAMPLINGS:
            problems.append(f"time_sampling must be one of {TIME_SAMPLINGS}, got {self.time_sampling!r}")
        if not self.lr > 0:
            problems.append(f"lr must be > 0, got {self.lr!r}")
        if self.weight_decay < 0:
            problems.append(f"weight_decay must be >= 0, got {self.weight_decay!r}")
        if problems:
            raise ValueError("invalid FlowConfig: " + "; ".join(problems))

    @classmethod
    def from_mapping(cls, cfg: Mapping[str, Any]) -> "FlowConfig":
        """Build from a dict or Hydra ``DictConfig`` (``configs/policy/flow.yaml``).

        The keys ``name``, ``checkpoint`` and ``temperature`` (used by :func:`rl.policies.loading.load`)
        are ignored; any other key that is not a field is an error.
        """
        if not isinstance(cfg, Mapping):
            cfg = to_container(cfg)
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(cfg) - fields - {"name", "checkpoint", "temperature"})
        if unknown:
            raise ValueError(f"unknown FlowConfig keys {unknown}; valid keys are {sorted(fields)}")
        return cls(**{k: v for k, v in cfg.items() if k in fields})


def to_container(cfg: Any) -> dict[str, Any]:
    try:
        from omegaconf import OmegaConf
    except ImportError as e:  # pragma: no cover - omegaconf ships with hydra-core
        raise TypeError(f"expected a mapping, got {type(cfg).__name__}") from e
    out = OmegaConf.to_container(cfg, resolve=True)
    if not isinstance(out, dict):
        raise TypeError(f"expected a mapping config, got {type(cfg).__name__}")
    return out
