"""The critics' configurations: shared fields, then each variant's own (Hydra structured configs).

``configs/critic/mc.yaml`` and ``configs/critic/cql_latent.yaml`` select these dataclasses as their
schemas (registered by :mod:`rl.schemas`), so an unknown key or an out-of-range choice
(``critic.loss=hl_guass``) fails when the command composes its config, naming the valid choices.
Each config holds only its own variant's fields. :class:`WithinStateConfig` is the budget of the
within-state ranking estimate that ``rerank-train-critic`` runs after training. This module
imports nothing heavy (no torch): the command schemas import it to check a config in a fraction
of a second.

``chunk_frame`` and ``object_block`` default to ``None``: the task's own setting (``chunk_frame``
and ``object_block`` in ``configs/task/<task>.yaml``), resolved by :func:`with_task_frame` when
the task is known. The other combinations that would silently do something other than asked
raise instead.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from enum import Enum, StrEnum
from typing import Any, ClassVar, Optional

from rl.frames import ChunkFrame


class Loss(StrEnum):
    """The MC critic's loss: squared error on standardised returns, or the HL-Gauss histogram loss."""

    mse = "mse"
    hl_gauss = "hl_gauss"


class Device(StrEnum):
    auto = "auto"
    cpu = "cpu"
    cuda = "cuda"


#: what the MC critic's chunk head regresses (MCConfig.target)
MC_TARGETS = ("return", "advantage")


def _plain(value: Any) -> Any:
    """An enum member as its string value (what the code compares and the checkpoint stores)."""
    return value.value if isinstance(value, Enum) else value


@dataclass
class CriticConfig:
    """What every critic shares.

    Attributes:
        name: the variant, ``"mc"`` or ``"cql_latent"`` (set by the subclass).
        hidden_sizes: hidden widths of the value MLP (MC members, or each of the two Q nets).
        chunk_frame: ``"absolute"``, ``"relative"`` or ``"object"`` chunk positions (see
            :mod:`rl.policies.features`); ``None``: the task's setting.
        object_block: with ``chunk_frame="object"``: the state block of the object's position.
        use_pose / use_joints: append ``("observation", "pose")`` / ``"joints"`` to the state when
            the dataset has them.
        lr, batch_size, epochs, weight_decay: Adam(W) optimisation of the value network;
            ``epochs`` counts the CQL epochs for ``cql_latent`` (after ``vae_epochs``).
        grad_clip_norm: clip the global gradient norm to this; ``0`` disables.
        gamma: the dataset's discount (the training command takes it from the dataset).
        seed: seeds initialisation, minibatch order, bootstrap weights and CQL negatives.
        device: ``"auto"`` (CUDA when available), ``"cpu"`` or ``"cuda"``.
        eval_batch_size: rows per forward pass when evaluating.
    """

    name: str = "mc"
    hidden_sizes: list[int] = field(default_factory=lambda: [256, 256])
    chunk_frame: Optional[ChunkFrame] = None
    object_block: Optional[str] = None
    use_pose: bool = True
    use_joints: bool = False
    lr: float = 3e-4
    batch_size: int = 256
    epochs: int = 50
    weight_decay: float = 0.0
    grad_clip_norm: float = 10.0
    gamma: float = 0.99
    seed: int = 0
    device: Device = Device.auto
    eval_batch_size: int = 8192

    def __post_init__(self) -> None:
        for f in fields(self):
            setattr(self, f.name, _plain(getattr(self, f.name)))
        self.hidden_sizes = [int(h) for h in self.hidden_sizes]
        self.validate()

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first field that is out of range."""
        expected = variant_schema(self.name)
        if not issubclass(type(self), expected):
            raise ValueError(f"critic {self.name!r} is configured by {expected.__name__}, not {type(self).__name__}")
        _one_of("chunk_frame", self.chunk_frame, tuple(f.value for f in ChunkFrame), optional=True)
        _one_of("device", self.device, tuple(d.value for d in Device))
        if self.chunk_frame == "object" and not self.object_block:
            raise ValueError("chunk_frame='object' needs object_block: the state block holding the object's position")
        for name in ("batch_size", "eval_batch_size"):
            _at_least(self, name, 1)
        _at_least(self, "epochs", 0)
        _widths(self, "hidden_sizes")
        _positive(self, "lr")
        for name in ("weight_decay", "grad_clip_norm"):
            _at_least(self, name, 0)
        if not 0.0 < self.gamma <= 1.0:
            raise ValueError(f"critic gamma must be in (0, 1], got {self.gamma}")

    def total_epochs(self) -> int:
        """The training epochs of every phase (one history row each): ``epochs`` here."""
        return self.epochs

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of builtins (what the checkpoint stores)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any], *, drop_unknown: bool = False) -> CriticConfig:
        """The config of the variant ``values["name"]`` names (default ``"mc"``); unknown keys are an
        error naming the valid ones, unless ``drop_unknown`` (reading a checkpoint written when
        one config held every variant's fields)."""
        if type(values).__module__.startswith("omegaconf"):
            from omegaconf import OmegaConf

            values = OmegaConf.to_container(values, resolve=True, enum_to_str=True)  # type: ignore[assignment]
        if not isinstance(values, Mapping):
            raise TypeError(f"a critic config must be a mapping, got {type(values).__name__}")
        name = values.get("name", CriticConfig.name)  # the schema's default variant where a mapping names none
        variant = variant_schema(name)
        known = {f.name for f in fields(variant)}
        unknown = sorted(set(values) - known)
        if unknown and not drop_unknown:
            raise ValueError(f"unknown {name} critic field(s) {unknown}; valid fields are {sorted(known)}")
        return variant(**{k: v for k, v in values.items() if k in known})

    @classmethod
    def coerce(cls, cfg: CriticConfig | Mapping[str, Any]) -> CriticConfig:
        """Accept a critic config (validated), or a dict / Hydra/OmegaConf config node of one
        variant's fields, typed through that variant's schema by its ``name`` (``"mc"`` where it
        names none; :func:`rl.config.typed`: the schema's defaults for what it leaves out, an
        unknown key a ``ValueError`` naming the closest field)."""
        if isinstance(cfg, CriticConfig):
            cfg.validate()
            return cfg
        from rl.config import typed

        if not isinstance(cfg, Mapping):
            raise TypeError(f"a critic config must be a CriticConfig or a mapping, got {type(cfg).__name__}")
        name = cfg.get("name", CriticConfig.name)  # the schema's default variant where a mapping names none
        return typed(variant_schema(name), cfg)


@dataclass
class MCConfig(CriticConfig):
    """The Monte Carlo return ensemble (:mod:`rl.critics.mc`).

    Attributes:
        ensemble_size: members K of the vectorised ensemble.
        loss: ``"hl_gauss"`` (histogram loss, the default: it measured best on lift, see
            docs/architecture.md) or ``"mse"`` on standardised returns.
        num_bins, hl_gauss_sigma: HL-Gauss bins and Gaussian width in bin widths (``0`` = two-hot).
        value_margin: the HL-Gauss support is the training returns' range widened by this fraction
            on each side.
        bootstrap: online bootstrap, each member weights each row by its own ``Poisson(1)`` draw.
        stop_fraction, patience: early stopping. ``stop_fraction`` of the *training* episodes
            (never the validation split, so the reported validation figures stay untuned) is held
            back as a stopping set; training ends after ``patience`` epochs without a lower
            stopping-set loss and keeps the weights of the best epoch. ``stop_fraction=0`` trains
            all ``epochs`` and keeps the last weights.
        target: ``"return"`` (each member regresses ``G``) or ``"advantage"``: a state baseline
            ``V_k(s)`` (the ``loss`` head, on the observation alone) regresses ``G`` and the chunk
            head regresses what the chunk adds at its state, ``G - V_k(s)`` (squared error, in
            units of the returns' std); the critic's value is ``V_k(s) + A_k(s, c)``. Ranking
            candidates at one state reads ``A`` alone, whose head no longer spends its capacity
            on where the state is (:mod:`rl.critics.mc`).
    """

    name: str = "mc"
    ensemble_size: int = 5
    loss: Loss = Loss.hl_gauss
    num_bins: int = 51
    hl_gauss_sigma: float = 0.75
    value_margin: float = 0.1
    bootstrap: bool = True
    stop_fraction: float = 0.15
    patience: int = 8
    target: str = "return"

    def validate(self) -> None:
        super().validate()
        _one_of("loss", self.loss, tuple(x.value for x in Loss))
        _one_of("target", self.target, MC_TARGETS)
        _at_least(self, "ensemble_size", 1)
        _at_least(self, "num_bins", 2 if self.loss == "hl_gauss" else 1)
        for name in ("hl_gauss_sigma", "value_margin"):
            _at_least(self, name, 0)
        if not 0.0 <= self.stop_fraction < 1.0:
            raise ValueError(f"critic stop_fraction must be in [0, 1), got {self.stop_fraction}")
        _at_least(self, "patience", 1)


@dataclass
class CQLLatentConfig(CriticConfig):
    """The TACO-RL-style latent plan critic (:mod:`rl.critics.latent`): a plan VAE warm start, then
    twin CQL(H) Q nets over latent plans, trained on the squared TD error.

    Attributes:
        latent_dim, vae_hidden_sizes, vae_epochs, vae_lr: the plan VAE and its warm start.
        kl_weight, kl_balance: beta of the KL term and the KL-balancing alpha (prior side).
        tau: Polyak rate of the target Q nets.
        cql_weight, cql_num_random, cql_temperature: the CQL(H) regulariser.
    """

    name: str = "cql_latent"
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

    def validate(self) -> None:
        self.vae_hidden_sizes = [int(h) for h in self.vae_hidden_sizes]
        super().validate()
        for name in ("latent_dim", "cql_num_random"):
            _at_least(self, name, 1)
        _at_least(self, "vae_epochs", 0)
        _widths(self, "vae_hidden_sizes")
        for name in ("vae_lr", "cql_temperature"):
            _positive(self, name)
        for name in ("kl_weight", "cql_weight"):
            _at_least(self, name, 0)
        if not 0.0 <= self.kl_balance <= 1.0:
            raise ValueError(f"critic kl_balance must be in [0, 1], got {self.kl_balance}")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"critic tau must be in (0, 1], got {self.tau}")

    def total_epochs(self) -> int:
        """The VAE warm start's ``vae_epochs``, then the ``epochs`` of CQL."""
        return self.vae_epochs + self.epochs


def variant_schema(name: str) -> type[CriticConfig]:
    """The config schema of the trainable critic ``name`` (:data:`rl.critics.registry.CRITICS`); a
    name that is not one is a ``ValueError`` naming those that are."""
    from rl.critics.registry import CRITICS, trained_critics

    part = CRITICS.get(name) if name in CRITICS else None
    if part is None or part.config is None:
        raise ValueError(f"critic name must be one of {tuple(trained_critics())}, got {name!r}")
    return part.config


@dataclass
class WithinStateConfig:
    """The budget of the within-state estimate (:mod:`rl.critics.within_state`, which re-exports it;
    it lives here, torch-free, because the training command's schema holds it).

    Attributes:
        states: held-out decision states branched (M); 0 skips the estimate.
        n: candidates per state (N), drawn from the data's own base policy.
        rollouts: rollouts per candidate (R); the truth is their mean return.
        min_candidate_spread: a state is drawn only where some candidate's tool path strays this
            far (metres; for non-pose chunks, any entry by this much) from the first candidate's.
        envs: simulations stepped together.
        common_noise: the candidates of one state meet the same continuation noise in their
            ``r``-th rollout (common random numbers), so the truth's differences between candidates
            carry the candidates' effect and little of the base's own sampling noise.
    """

    states: int = 20
    n: int = 16
    rollouts: int = 2
    min_candidate_spread: float = 5e-3
    envs: int = 64
    common_noise: bool = False

    AT_LEAST: ClassVar[dict[str, int]] = {"states": 0, "n": 2, "rollouts": 1, "envs": 1}


def _one_of(field_name: str, value: Any, allowed: tuple[str, ...], optional: bool = False) -> None:
    if optional and value is None:
        return
    if value not in allowed:
        raise ValueError(f"critic {field_name} must be one of {allowed}, got {value!r}")


def _at_least(cfg: CriticConfig, name: str, low: float) -> None:
    if getattr(cfg, name) < low:
        raise ValueError(f"critic {name} must be >= {low}, got {getattr(cfg, name)}")


def _positive(cfg: CriticConfig, name: str) -> None:
    if not getattr(cfg, name) > 0:
        raise ValueError(f"critic {name} must be > 0, got {getattr(cfg, name)}")


def _widths(cfg: CriticConfig, name: str) -> None:
    sizes = getattr(cfg, name)
    if not sizes or min(sizes) < 1:
        raise ValueError(f"critic {name} must be a non-empty list of positive widths, got {sizes}")
