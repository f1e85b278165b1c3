"""The critic's configuration: one dataclass, Hydra structured-config friendly.

``configs/critic/mc.yaml`` and ``configs/critic/cql_latent.yaml`` mirror these defaults field for
field (a test checks it). Fields marked *mc only* are ignored by ``cql_latent`` and vice versa;
the few combinations that would silently do something other than asked raise instead.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from typing import Any

CRITIC_NAMES = ("mc", "cql_latent")
LOSSES = ("mse", "hl_gauss")
CHUNK_FRAMES = ("absolute", "relative", "object")
DEVICES = ("auto", "cpu", "cuda")


@dataclass
class CriticConfig:
    """Everything that defines how a critic is built and trained.

    Shared:
        name: ``"mc"`` (Monte Carlo return ensemble, :mod:`rl.critics.mc`) or ``"cql_latent"``
            (TACO-RL-style latent plan critic, :mod:`rl.critics.latent`).
        hidden_sizes: hidden widths of the value MLP (MC members, or each of the two Q nets).
        chunk_frame: ``"absolute"``, ``"relative"`` or ``"object"`` chunk positions (see :mod:`rl.critics.features`).
        object_block: with ``chunk_frame="object"``: the state block of the object's position.
        use_pose / use_joints: append ``("observation", "pose")`` / ``"joints"`` to the state when
            the dataset has them.
        lr, batch_size, epochs, weight_decay: Adam(W) optimisation of the value network;
            ``epochs`` counts the CQL epochs for ``cql_latent`` (after ``vae_epochs``).
        grad_clip_norm: clip the global gradient norm to this; ``0`` disables.
        gamma: the dataset's discount. The MC critic regresses the stored ``return_to_go`` and does
            not use it; ``cql_latent`` uses ``gamma ** k`` in its backup and checks that it is
            consistent with the stored returns.
        seed: seeds initialisation, minibatch order, bootstrap weights and CQL negatives.
        device: ``"auto"`` (CUDA when available), ``"cpu"`` or ``"cuda"``.
        eval_batch_size: rows per forward pass when evaluating.

    MC only:
        ensemble_size: members K of the vectorised ensemble.
        loss: ``"mse"`` on standardised returns, or ``"hl_gauss"`` (histogram loss).
        num_bins, hl_gauss_sigma: HL-Gauss bins and Gaussian width in bin widths (``0`` = two-hot).
        value_margin: the HL-Gauss support is the training returns' range widened by this fraction
            on each side.
        bootstrap: online bootstrap, each member weights each row by its own ``Poisson(1)`` draw.
        stop_fraction, patience: early stopping. ``stop_fraction`` of the *training* episodes
            (never the validation split, so the reported validation figures stay untuned) is held
            back as a stopping set; training ends after ``patience`` epochs without a lower
            stopping-set loss and keeps the weights of the best epoch. ``stop_fraction=0`` trains
            all ``epochs`` and keeps the last weights.

    cql_latent only:
        latent_dim, vae_hidden_sizes, vae_epochs, vae_lr: the plan VAE and its warm start.
        kl_weight, kl_balance: beta of the KL term and the KL-balancing alpha (prior side).
        tau: Polyak rate of the target Q nets.
        cql_weight, cql_num_random, cql_temperature: the CQL(H) regulariser.
    """

    name: str = "mc"
    ensemble_size: int = 5
    hidden_sizes: list[int] = field(default_factory=lambda: [256, 256])
    loss: str = "mse"
    num_bins: int = 51
    hl_gauss_sigma: float = 0.75
    value_margin: float = 0.1
    bootstrap: bool = True
    stop_fraction: float = 0.15
    patience: int = 8
    chunk_frame: str = "absolute"
    object_block: str | None = None
    use_pose: bool = True
    use_joints: bool = False
    lr: float = 3e-4
    batch_size: int = 256
    epochs: int = 50
    weight_decay: float = 0.0
    grad_clip_norm: float = 10.0
    gamma: float = 0.99
    seed: int = 0
    device: str = "auto"
    eval_batch_size: int = 8192
    latent_dim: int = 16
    vae_hidden_sizes: list[int] = field(default_factory=lambda: [256, 256])
    vae_epochs: int = 5
    vae_lr: float = 1e-3
    kl_weight: float = 1e-3
    kl_balance: float = 0.8
    tau: float = 0.005
    cql_weight: float = 1.0
    cql_num_random: int = 4
    cql_temperature: float = 1.0

    def __post_init__(self) -> None:
        self.hidden_sizes = [int(h) for h in self.hidden_sizes]
        self.vae_hidden_sizes = [int(h) for h in self.vae_hidden_sizes]
        self.validate()

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first field that is out of range."""
        _one_of("name", self.name, CRITIC_NAMES)
        _one_of("loss", self.loss, LOSSES)
        _one_of("chunk_frame", self.chunk_frame, CHUNK_FRAMES)
        _one_of("device", self.device, DEVICES)
        for name in ("ensemble_size", "num_bins", "batch_size", "eval_batch_size", "latent_dim",
                     "cql_num_random"):
            if getattr(self, name) < 1:
                raise ValueError(f"CriticConfig.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("epochs", "vae_epochs"):
            if getattr(self, name) < 0:
                raise ValueError(f"CriticConfig.{name} must be >= 0, got {getattr(self, name)}")
        for name in ("hidden_sizes", "vae_hidden_sizes"):
            sizes = getattr(self, name)
            if not sizes or min(sizes) < 1:
                raise ValueError(f"CriticConfig.{name} must be a non-empty list of positive widths, got {sizes}")
        if self.num_bins < 2 and self.loss == "hl_gauss":
            raise ValueError(f"CriticConfig.num_bins must be >= 2 for loss='hl_gauss', got {self.num_bins}")
        for name in ("lr", "vae_lr", "cql_temperature"):
            if not getattr(self, name) > 0:
                raise ValueError(f"CriticConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in ("weight_decay", "grad_clip_norm", "hl_gauss_sigma", "value_margin",
                     "kl_weight", "cql_weight"):
            if getattr(self, name) < 0:
                raise ValueError(f"CriticConfig.{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.stop_fraction < 1.0:
            raise ValueError(f"CriticConfig.stop_fraction must be in [0, 1), got {self.stop_fraction}")
        if self.patience < 1:
            raise ValueError(f"CriticConfig.patience must be >= 1, got {self.patience}")
        if not 0.0 < self.gamma <= 1.0:
            raise ValueError(f"CriticConfig.gamma must be in (0, 1], got {self.gamma}")
        if not 0.0 <= self.kl_balance <= 1.0:
            raise ValueError(f"CriticConfig.kl_balance must be in [0, 1], got {self.kl_balance}")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"CriticConfig.tau must be in (0, 1], got {self.tau}")

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of builtins (what the checkpoint stores)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> CriticConfig:
        """Build from a dict or an OmegaConf ``DictConfig``; unknown keys are an error."""
        if _is_omegaconf(values):
            from omegaconf import OmegaConf

            values = OmegaConf.to_container(values, resolve=True)  # type: ignore[assignment]
        if not isinstance(values, Mapping):
            raise TypeError(f"CriticConfig.from_dict expects a mapping, got {type(values).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown CriticConfig field(s) {unknown}; valid fields are {sorted(known)}")
        return cls(**dict(values))

    @classmethod
    def coerce(cls, cfg: CriticConfig | Mapping[str, Any]) -> CriticConfig:
        """Accept a ``CriticConfig``, a dict, or a Hydra/OmegaConf config node."""
        if isinstance(cfg, cls):
            cfg.validate()
            return cfg
        return cls.from_dict(cfg)


def register_configs(group: str = "critic", name: str = "base_critic") -> None:
    """Store :class:`CriticConfig` in Hydra's ConfigStore as the schema of ``group``."""
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(group=group, name=name, node=CriticConfig)


def _is_omegaconf(obj: object) -> bool:
    return type(obj).__module__.startswith("omegaconf")


def _one_of(field_name: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise ValueError(f"CriticConfig.{field_name} must be one of {allowed}, got {value!r}")
