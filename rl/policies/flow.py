"""Conditional flow-matching (rectified flow) policy over action chunks.

The policy models the distribution of a whole chunk ``x1 in R^{T x D}`` given an observation
``o`` (the flat task state, and the 16D tool pose when the data has it). A velocity field
``v_theta(x_t, t, o)`` is regressed onto the straight path from Gaussian noise to data
(rectified flow, Liu et al. 2022; flow matching, Lipman et al. 2022):

.. math::

    x_0 \\sim \\mathcal N(0, I), \\quad x_t = (1 - t)\\, x_0 + t\\, x_1, \\quad
    \\mathcal L(\\theta) = \\mathbb E_{t, x_0, (o, x_1)}
        \\tfrac{1}{TD} \\lVert v_\\theta(x_t, t, o) - (x_1 - x_0) \\rVert^2

with ``t ~ U(0, 1)`` (``time_sampling="uniform"``) or ``t = sigmoid(u), u ~ N(0, 1)``
(``"logit_normal"``, which spends more of the training signal on the middle of the path).
Sampling integrates ``dx/dt = v_theta(x, t, o)`` from ``t = 0`` (noise) to ``t = 1`` (data)
with ``num_steps`` explicit Euler steps ``x_{k+1} = x_k + v_theta(x_k, k/K, o) / K``.

Everything the network sees is standardised (:mod:`rl.policies.normalize`): the observation
features ``[state, pose]`` and the flattened chunk targets, with statistics fitted on the
training set and stored in the checkpoint.

Pose chunks (``D = 16``, per arm ``[x, y, z, qw, qx, qy, qz, g]``, left then right, camera
frame) get two extra treatments:

* ``target_frame="delta"``: the network's target positions are relative to the current tool
  positions of the same arm, ``x1[t, pos_a] = chunk[t, pos_a] - pose[pos_a]``; quaternions and
  grippers stay absolute. :meth:`FlowChunkPolicy.sample` adds the pose back, so it always
  returns absolute chunks.
* Returned quaternions are re-normalised to unit length and made sign-continuous: the first
  step agrees in sign with the current pose's quaternion (``<q_pose, q_0> >= 0``) and every
  later step with the one before (``<q_{t-1}, q_t> >= 0``), the same rule as
  :func:`rl.robot.pose.make_pose_continuous` (vectorised here, because it sits on the sampling
  path). Without a pose in the observation, the first step is made ``qw >= 0``.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from torch import nn
from tqdm import tqdm

from rl.keys import CHUNK, POSE, POSE_DIM, STATE
from rl.policies.base import all_finite
from rl.policies.noise import RowNoise, row_seeds
from rl.policies.normalize import Standardizer

CHECKPOINT_FORMAT = "chunk-rerank.flow"
CHECKPOINT_VERSION = 1

TARGET_FRAMES = ("absolute", "delta")
TIME_SAMPLINGS = ("uniform", "logit_normal")

# indices into a 16D pose: per arm 8 numbers [x, y, z, qw, qx, qy, qz, g]
POSITION_IDX = (0, 1, 2, 8, 9, 10)
QUAT_SLICES = (slice(3, 7), slice(11, 15))

LAYOUT_FIELDS = ("state_dim", "has_pose", "chunk_len", "action_dim", "task")


# --------------------------------------------------------------------------------------------
# configuration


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

        The keys ``name`` and ``checkpoint`` (used by :func:`rl.policies.loading.load`) are
        ignored; any other key that is not a field is an error.
        """
        if not isinstance(cfg, Mapping):
            cfg = _to_container(cfg)
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(cfg) - fields - {"name", "checkpoint"})
        if unknown:
            raise ValueError(f"unknown FlowConfig keys {unknown}; valid keys are {sorted(fields)}")
        return cls(**{k: v for k, v in cfg.items() if k in fields})


def _to_container(cfg: Any) -> dict[str, Any]:
    try:
        from omegaconf import OmegaConf
    except ImportError as e:  # pragma: no cover - omegaconf ships with hydra-core
        raise TypeError(f"expected a mapping, got {type(cfg).__name__}") from e
    out = OmegaConf.to_container(cfg, resolve=True)
    if not isinstance(out, dict):
        raise TypeError(f"expected a mapping config, got {type(cfg).__name__}")
    return out


def resolve_device(name: str) -> torch.device:
    """``"auto"`` → ``cuda`` when available, else ``cpu``; anything else → ``torch.device``."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


# --------------------------------------------------------------------------------------------
# network


class SinusoidalTimeEmbedding(nn.Module):
    """``t in [0, 1]`` → ``[sin(2π f_i t), cos(2π f_i t)]`` with ``f_i`` log-spaced in [1, 500]."""

    freqs: torch.Tensor

    def __init__(self, dim: int) -> None:
        super().__init__()
        half = dim // 2
        self.register_buffer("freqs", 2 * math.pi * torch.logspace(0, math.log10(500.0), half), persistent=False)

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        a = t.reshape(-1, 1) * self.freqs
        return torch.cat([a.sin(), a.cos()], dim=-1)


class ObsEncoder(nn.Module):
    """Standardised observation features ``[B, F]`` → conditioning vector ``[B, hidden]``."""

    def __init__(self, in_dim: int, hidden: int) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(in_dim, hidden), nn.SiLU(), nn.Linear(hidden, hidden), nn.SiLU())

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        return self.net(feats)


class VelocityField(nn.Module):
    """``v_theta(x_t, t, c)`` on the flattened, standardised chunk ``x_t [M, T*D]``.

    The first layer is split into projections that are summed,
    ``h_1 = silu(W_x x_t + pre)`` with ``pre = W_t emb(t) + W_c c + b_1``, so that the
    conditioning term is computed once per observation and time step (:meth:`conditioning`)
    and shared by all ``n`` samples; ``depth`` hidden layers of width ``hidden`` in all.

    Without autograd (sampling) the matrix products run as ``addmm(b, h, W^T)`` on cached,
    contiguous transposed weights: for the small row counts of sampling, MKL's kernel on a
    transposed *view* (what ``nn.Linear`` passes) is about twice as slow. The cache is keyed on
    each weight's storage and version counter, so optimiser steps and ``load_state_dict``
    invalidate it.

    :meth:`integrate` runs all Euler steps of sampling in one call: the time terms
    ``W_t emb(t_k) + b_1`` of the ``K`` steps are cached like the weights (:meth:`time_bias`),
    the conditioning ``pre`` is formed per *observation* ``[B, hidden]`` and broadcast over its
    ``n`` samples (for ``B = 1`` as the ``addmm`` bias itself), and every step reuses the same
    output buffers.

    When ``hidden < 2 * flat_dim`` (the default sizes) the loop also carries the first layer's
    input product instead of ``x``. With ``u_k = x_k W_x^T`` and ``v_k = h_k W_o^T + b_o``
    (``h_k`` the last hidden layer), the Euler step gives, exactly in real arithmetic,

    .. math::

        u_{k+1} = u_k + \\tfrac1K h_k (W_o^T W_x^T) + \\tfrac1K b_o W_x^T, \\qquad
        x_K = x_0 + \\tfrac1K \\bigl(\\textstyle\\sum_k h_k\\bigr) W_o^T + b_o,

    so each step needs one ``[hidden, hidden]`` product (``W_o^T W_x^T``, cached) where it needed
    ``W_o^T`` then ``W_x^T``, the constant ``b_o W_x^T / K`` drift goes into the per-step
    conditioning, and ``W_o^T`` is applied once at the end: ``depth`` products per step instead of
    ``depth + 1``. Same network, same ``K`` Euler steps, the same chunks up to float rounding
    (``tests/rl/policies/test_flow.py`` checks both paths against the plain loop; their error
    against a float64 reference is the same).
    """

    def __init__(self, flat_dim: int, cond_dim: int, hidden: int, depth: int, time_dim: int) -> None:
        super().__init__()
        self.time_emb = SinusoidalTimeEmbedding(time_dim)
        self.in_x = nn.Linear(flat_dim, hidden)
        self.in_t = nn.Linear(time_dim, hidden, bias=False)
        self.in_c = nn.Linear(cond_dim, hidden, bias=False)
        self.hidden = nn.ModuleList(nn.Linear(hidden, hidden) for _ in range(depth - 1))
        self.out = nn.Linear(hidden, flat_dim)
        self._packed: tuple[tuple, list[tuple[torch.Tensor, torch.Tensor]]] | None = None
        self._time_bias: tuple[tuple, torch.Tensor] | None = None
        self._fused: tuple[list, torch.Tensor, torch.Tensor] | None = None

    def project_cond(self, cond: torch.Tensor) -> torch.Tensor:
        """``W_c c``: ``[B, cond_dim]`` → ``[B, hidden]``."""
        return self.in_c(cond)

    def conditioning(self, t: torch.Tensor, cond_proj: torch.Tensor) -> torch.Tensor:
        """``pre = W_t emb(t) + cond_proj + b_1`` of shape ``[*t.shape, hidden]`` broadcast with
        ``cond_proj``: ``t [M]`` or ``[1]`` with ``cond_proj [M, hidden]`` gives ``[M, hidden]``;
        ``t [K, 1]`` with ``cond_proj [1, M, hidden]`` gives all ``K`` steps, ``[K, M, hidden]``."""
        t_proj = self.in_t(self.time_emb(t)).reshape(*t.shape, -1)
        return t_proj + cond_proj + self.in_x.bias

    def forward(
        self,
        x: torch.Tensor,
        t: torch.Tensor | None = None,
        cond_proj: torch.Tensor | None = None,
        *,
        pre: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``x [M, T*D]`` and either ``t [M]|[1]`` with ``cond_proj [M, hidden]``, or the
        precomputed ``pre [M, hidden]`` of :meth:`conditioning` → velocity ``[M, T*D]``."""
        if pre is None:
            if t is None or cond_proj is None:
                raise ValueError("VelocityField needs either (t, cond_proj) or pre")
            pre = self.conditioning(t, cond_proj)
        if torch.is_grad_enabled():
            h = F.silu(F.linear(x, self.in_x.weight) + pre)
            for layer in self.hidden:
                h = F.silu(layer(h))
            return self.out(h)
        packed = self._packed_weights()
        h = F.silu(torch.addmm(pre, x, packed[0][0]))
        for w_t, b in packed[1:-1]:
            h = F.silu(torch.addmm(b, h, w_t))
        w_t, b = packed[-1]
        return torch.addmm(b, h, w_t)

    def time_bias(self, steps: int) -> torch.Tensor:
        """``W_t emb(k / K) + b_1`` for the ``K = steps`` Euler steps, ``[K, hidden]`` (cached per
        ``K``, device and the version of ``W_t`` and ``b_1``; computed without autograd)."""
        w, b = self.in_t.weight, self.in_x.bias
        key = (int(steps), w.device, w.data_ptr(), w._version, b.data_ptr(), b._version)
        if self._time_bias is None or self._time_bias[0] != key:
            with torch.no_grad():
                ts = torch.arange(steps, device=w.device, dtype=torch.float32) * (1.0 / steps)
                tb = self.conditioning(ts, torch.zeros((), device=w.device))
            self._time_bias = (key, tb)
        return self._time_bias[1]

    def integrate(
        self, x: torch.Tensor, cond_proj: torch.Tensor, steps: int, *, fused: bool | None = None
    ) -> torch.Tensor:
        """``steps`` explicit Euler steps ``x <- x + v(x, k/K, c) / K`` without autograd, in place.

        ``x [B*n, T*D]`` holds ``n`` consecutive rows per observation; ``cond_proj [B, hidden]``
        is :meth:`project_cond` of the ``B`` observations. Returns ``x``: what calling
        :meth:`forward` once per step with ``pre = cond_proj.repeat_interleave(n, 0) + t_k``
        gives, up to float rounding. ``fused`` picks the loop (class docstring); ``None``: the
        carried first-layer product when ``hidden < 2 * flat_dim``.
        """
        if torch.is_grad_enabled():
            raise RuntimeError("VelocityField.integrate is the sampling path; call it under torch.no_grad()")
        b, m = cond_proj.shape[0], x.shape[0]
        if b < 1 or m % b:
            raise ValueError(f"x has {m} rows, not a multiple of the {b} conditioning rows")
        n = m // b
        dt = 1.0 / steps
        packed = self._packed_weights()
        flat_dim, hidden = packed[0][0].shape
        if fused is None:
            fused = hidden < 2 * flat_dim
        pre_steps = cond_proj.unsqueeze(0) + self.time_bias(steps).unsqueeze(1)  # [K, B, hidden]
        bufs = (x.new_empty(m, hidden), x.new_empty(m, hidden))
        if not fused:
            v = torch.empty_like(x)
            for k in range(steps):
                pre = pre_steps[k] if b == 1 or n == 1 else pre_steps[k].repeat_interleave(n, dim=0)
                self._euler_step(x, pre, packed, bufs, v, dt)
            return x
        w_oi, b_oi = self._fused_weights(packed)
        # u_k = x_k W_x^T less the drift k/K b_o W_x^T, which joins the conditioning of step k
        pre_steps.add_(torch.arange(steps, device=x.device, dtype=x.dtype).view(steps, 1, 1) * (dt * b_oi))
        u = torch.mm(x, packed[0][0])
        h_sum = torch.zeros_like(u)
        for k in range(steps):
            pre = pre_steps[k] if b == 1 or n == 1 else pre_steps[k].repeat_interleave(n, dim=0)
            self._fused_step(u, pre, packed, w_oi, h_sum, bufs, dt, last=k == steps - 1)
        w_o, b_o = packed[-1]
        return x.addmm_(h_sum, w_o, alpha=dt).add_(b_o, alpha=steps * dt)

    @staticmethod
    def _euler_step(
        x: torch.Tensor,
        pre: torch.Tensor,
        packed: list[tuple[torch.Tensor, torch.Tensor]],
        bufs: tuple[torch.Tensor, torch.Tensor],
        v: torch.Tensor,
        dt: float,
    ) -> None:
        """One step of :meth:`integrate`: ``x += dt * v(x)``, writing only into ``bufs``, ``v`` and ``x``."""
        h = torch.addmm(pre, x, packed[0][0], out=bufs[0])
        torch.nn.functional.silu(h, inplace=True)
        for i, (w_t, bias) in enumerate(packed[1:-1]):
            h = torch.addmm(bias, h, w_t, out=bufs[(i + 1) % 2])
            torch.nn.functional.silu(h, inplace=True)
        w_t, bias = packed[-1]
        torch.addmm(bias, h, w_t, out=v)
        x.add_(v, alpha=dt)

    @staticmethod
    def _fused_step(
        u: torch.Tensor,
        pre: torch.Tensor,
        packed: list[tuple[torch.Tensor, torch.Tensor]],
        w_oi: torch.Tensor,
        h_sum: torch.Tensor,
        bufs: tuple[torch.Tensor, torch.Tensor],
        dt: float,
        last: bool,
    ) -> None:
        """One step of the carried-product loop: ``h_sum += h_k``, ``u += dt * h_k (W_o^T W_x^T)``."""
        h = torch.add(u, pre, out=bufs[0])
        torch.nn.functional.silu(h, inplace=True)
        for i, (w_t, bias) in enumerate(packed[1:-1]):
            h = torch.addmm(bias, h, w_t, out=bufs[(i + 1) % 2])
            torch.nn.functional.silu(h, inplace=True)
        h_sum.add_(h)
        if not last:  # the last step's u is never used
            u.addmm_(h, w_oi, alpha=dt)

    def _fused_weights(self, packed: list[tuple[torch.Tensor, torch.Tensor]]) -> tuple[torch.Tensor, torch.Tensor]:
        """``(W_o^T W_x^T [hidden, hidden], b_o W_x^T [hidden])``, cached with the packed weights."""
        if self._fused is None or self._fused[0] is not packed:
            w_x, (w_o, b_o) = packed[0][0], packed[-1]
            self._fused = (packed, w_o @ w_x, b_o @ w_x)
        return self._fused[1], self._fused[2]

    def _packed_weights(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        layers = [self.in_x, *self.hidden, self.out]
        key = tuple((lin.weight.data_ptr(), lin.weight._version, lin.bias.data_ptr(), lin.bias._version) for lin in layers)
        if self._packed is None or self._packed[0] != key:
            with torch.no_grad():
                packed = [(lin.weight.detach().t().contiguous(), lin.bias.detach().clone()) for lin in layers]
            self._packed = (key, packed)
        return self._packed[1]


class FlowNet(nn.Module):
    """The trainable part of a :class:`FlowChunkPolicy`: encoder plus velocity field."""

    def __init__(self, obs_dim: int, flat_dim: int, cfg: FlowConfig) -> None:
        super().__init__()
        self.encoder = ObsEncoder(obs_dim, cfg.hidden)
        self.velocity = VelocityField(flat_dim, cfg.hidden, cfg.hidden, cfg.depth, cfg.time_dim)


# --------------------------------------------------------------------------------------------
# pose-chunk helpers


def canonicalize_pose_chunk(chunk: torch.Tensor, pose: torch.Tensor | None = None) -> torch.Tensor:
    """Unit, sign-continuous quaternions in pose chunks ``[..., T, 16]``.

    Each arm's ``q_t`` is divided by its norm (a degenerate ``|q| < 1e-6`` becomes the pose's
    quaternion, or identity without a pose), then multiplied by ``f_t = prod_{j<=t} s_j`` with
    ``s_0 = sign<q_ref, q_0>`` and ``s_j = sign<q_{j-1}, q_j>`` (``sign 0 = +1``): flipping
    ``q_{t-1}`` flips its product with ``q_t``, so the cumulative product of signs makes every
    consecutive inner product ``>= 0``. ``q_ref`` is the arm's quaternion in ``pose [..., 16]``
    (broadcast over time), or ``[1, 0, 0, 0]`` when ``pose`` is ``None``.
    """
    if chunk.shape[-1] != POSE_DIM:
        raise ValueError(f"canonicalize_pose_chunk expects [..., T, {POSE_DIM}] pose chunks, got {tuple(chunk.shape)}")
    return _canonicalize_pose_chunk_(chunk.clone(memory_format=torch.contiguous_format), pose)


def _canonicalize_pose_chunk_(out: torch.Tensor, pose: torch.Tensor | None) -> torch.Tensor:
    """:func:`canonicalize_pose_chunk` in place on a contiguous ``out [..., T, 16]``."""
    # both arms at once: [..., T, 16] viewed as [..., T, arm, 8], quaternions at [..., 3:7]
    # (QUAT_SLICES); the arithmetic is the same, element for element, as arm by arm
    t_len = out.shape[-2]
    quats = out.view(*out.shape[:-1], 2, POSE_DIM // 2).narrow(-1, 3, 4)  # [..., T, 2, 4], a view
    if pose is None:
        ref = quats.new_tensor([1.0, 0.0, 0.0, 0.0]).expand(*quats.shape[:-3], 1, 2, 4)
    else:
        ref = pose.reshape(*pose.shape[:-1], 2, POSE_DIM // 2).narrow(-1, 3, 4).unsqueeze(-3).to(quats)
        ref = ref / torch.linalg.vector_norm(ref, dim=-1, keepdim=True).clamp_min(1e-12)
    norm = torch.linalg.vector_norm(quats, dim=-1, keepdim=True)
    q = torch.where(norm < 1e-6, ref, quats / norm.clamp_min(1e-6))
    prev = torch.cat([ref.expand(*q.shape[:-3], 1, 2, 4), q.narrow(-3, 0, t_len - 1)], dim=-3)
    sign = torch.where((prev * q).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(q)
    quats.copy_(q * sign.cumprod(dim=-3))
    return out


def mean_pairwise_distance(chunks: torch.Tensor, dims: Sequence[int] | None = None) -> float:
    """Diversity of ``n`` chunk samples ``[n, T, D]``: mean over pairs ``i < j`` of
    ``|| x_i - x_j ||_2`` where ``x`` is the chunk restricted to ``dims`` and flattened.

    ``dims`` defaults to the six position coordinates for pose chunks (``D = 16``) and to every
    dimension otherwise. Compare the figure for a policy's samples at one state with the same
    figure for the data's chunks at that state: a much smaller value means mode collapse.
    """
    if chunks.ndim != 3 or chunks.shape[0] < 2:
        raise ValueError(f"mean_pairwise_distance expects [n, T, D] with n >= 2, got {tuple(chunks.shape)}")
    if dims is None:
        dims = POSITION_IDX if chunks.shape[-1] == POSE_DIM else range(chunks.shape[-1])
    flat = chunks[..., list(dims)].reshape(chunks.shape[0], -1).double()
    return float(torch.pdist(flat).mean())


def _positions_to_delta(chunk: torch.Tensor, pose: torch.Tensor, sign: float) -> torch.Tensor:
    """``chunk [M, T, 16]`` positions minus (``sign=-1``) or plus (``+1``) ``pose [M, 16]``'s."""
    out = chunk.clone()
    idx = list(POSITION_IDX)
    out[..., idx] = chunk[..., idx] + sign * pose[..., None, idx]
    return out


# --------------------------------------------------------------------------------------------
# the policy


class FlowChunkPolicy(nn.Module):
    """A :class:`~rl.policies.base.ChunkPolicy` that samples chunks with a learned flow.

    Build one with :func:`train_flow` or :meth:`load`. Attributes ``chunk_len`` (``T``),
    ``action_dim`` (``D``), ``state_dim``, ``has_pose`` (whether the pose is an input) and
    ``task`` describe the data it was trained on (:attr:`layout`).
    """

    def __init__(
        self,
        cfg: FlowConfig,
        *,
        state_dim: int,
        chunk_len: int,
        action_dim: int,
        has_pose: bool,
        task: str = "",
        obs_norm: Standardizer | None = None,
        chunk_norm: Standardizer | None = None,
    ) -> None:
        super().__init__()
        cfg.validate()
        if min(state_dim, chunk_len, action_dim) < 1:
            raise ValueError(
                f"state_dim, chunk_len and action_dim must be >= 1, got {state_dim}, {chunk_len}, {action_dim}"
            )
        if cfg.target_frame == "delta" and not (has_pose and action_dim == POSE_DIM):
            raise ValueError(
                "target_frame='delta' needs pose chunks (action_dim=16) and ('observation', 'pose') in the "
                f"data, got action_dim={action_dim}, has_pose={has_pose}; use target_frame='absolute'"
            )
        self.cfg = cfg
        self.state_dim = int(state_dim)
        self.chunk_len = int(chunk_len)
        self.action_dim = int(action_dim)
        self.has_pose = bool(has_pose)
        self.task = str(task)
        self.num_steps = cfg.num_steps
        obs_dim = self.state_dim + (POSE_DIM if self.has_pose else 0)
        flat_dim = self.chunk_len * self.action_dim
        self.obs_norm = obs_norm if obs_norm is not None else Standardizer(obs_dim)
        self.chunk_norm = chunk_norm if chunk_norm is not None else Standardizer(flat_dim)
        if self.obs_norm.dim != obs_dim or self.chunk_norm.dim != flat_dim:
            raise ValueError(
                f"normaliser sizes ({self.obs_norm.dim}, {self.chunk_norm.dim}) do not match the layout: "
                f"obs features {obs_dim} = state {self.state_dim} + pose {POSE_DIM if self.has_pose else 0}, "
                f"chunk {flat_dim} = {self.chunk_len} x {self.action_dim}"
            )
        self.net = FlowNet(obs_dim, flat_dim, cfg)

    # ---- description ---------------------------------------------------------------------

    @property
    def layout(self) -> dict[str, Any]:
        """``{state_dim, has_pose, chunk_len, action_dim, task}``, as stored in a checkpoint."""
        return {
            "state_dim": self.state_dim,
            "has_pose": self.has_pose,
            "chunk_len": self.chunk_len,
            "action_dim": self.action_dim,
            "task": self.task,
        }

    @property
    def device(self) -> torch.device:
        return self.obs_norm.mean.device

    @property
    def pose_chunks(self) -> bool:
        """Chunks are 16D pose targets (quaternion handling applies) iff ``action_dim == 16``."""
        return self.action_dim == POSE_DIM

    def reset(self, batch_size: int) -> None:
        """Stateless: nothing to forget between episodes."""

    # ---- observation handling ------------------------------------------------------------

    def _read_obs(self, obs: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Validated ``(state [B, S], pose [B, 16] or None)`` on the policy's device.

        The pose is required when the network takes it (``has_pose``) or the frame is delta;
        with pose chunks it is also used, when present, to sign-align quaternions.
        """
        if not isinstance(obs, TensorDictBase):
            raise TypeError(f"FlowChunkPolicy.sample expects a TensorDict observation, got {type(obs).__name__}")
        state = obs.get(STATE, None)
        if state is None:
            raise ValueError(f"observation lacks {STATE}; the flow policy needs the flat task state [B, {self.state_dim}]")
        if state.ndim != 2:
            raise ValueError(
                f"{STATE} must be [B, S] (batch size [B]); got shape {tuple(state.shape)}. "
                "For a single observation use obs.unsqueeze(0)."
            )
        if state.shape[-1] != self.state_dim:
            raise ValueError(
                f"{STATE} has dimension {state.shape[-1]}, but this policy was trained on state_dim="
                f"{self.state_dim} (task {self.task!r}); the observation comes from a different task or layout"
            )
        _check_finite(state, STATE)
        pose = None
        need_pose = self.has_pose or self.cfg.target_frame == "delta"
        pose_in = obs.get(POSE, None) if (need_pose or self.pose_chunks) else None
        if pose_in is not None:
            pose = pose_in
            if pose.shape != (state.shape[0], POSE_DIM):
                raise ValueError(f"{POSE} must be [B, {POSE_DIM}] with B={state.shape[0]}, got {tuple(pose.shape)}")
            _check_finite(pose, POSE)
            pose = pose.to(self.device, torch.float32)
        elif need_pose:
            raise ValueError(
                f"observation lacks {POSE}, which this policy was trained with (has_pose={self.has_pose}, "
                f"target_frame={self.cfg.target_frame!r})"
            )
        return state.to(self.device, torch.float32), pose

    def _features(self, state: torch.Tensor, pose: torch.Tensor | None) -> torch.Tensor:
        feats = torch.cat([state, pose], dim=-1) if self.has_pose else state
        return self.obs_norm(feats)

    def chunk_to_target(self, chunk: torch.Tensor, pose: torch.Tensor | None) -> torch.Tensor:
        """Absolute chunks ``[M, T, D]`` → standardised network targets ``[M, T*D]``."""
        if self.cfg.target_frame == "delta":
            assert pose is not None
            chunk = _positions_to_delta(chunk, pose, -1.0)
        return self.chunk_norm(chunk.reshape(chunk.shape[0], -1))

    def target_to_chunk(self, y: torch.Tensor, pose: torch.Tensor | None) -> torch.Tensor:
        """Standardised network outputs ``[M, T*D]`` → absolute chunks ``[M, T, D]``.

        Inverse of :meth:`chunk_to_target`, followed by :func:`canonicalize_pose_chunk` for
        pose chunks.
        """
        chunk = self.chunk_norm.inverse(y).reshape(y.shape[0], self.chunk_len, self.action_dim)
        if self.cfg.target_frame == "delta":
            assert pose is not None
            chunk = _positions_to_delta(chunk, pose, +1.0)
        if self.pose_chunks:
            chunk = _canonicalize_pose_chunk_(chunk, pose)  # chunk is a fresh tensor here
        return chunk

    # ---- training and sampling -----------------------------------------------------------

    def flow_loss(
        self, feats: torch.Tensor, target: torch.Tensor, x0: torch.Tensor | None = None, t: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Flow-matching loss on standardised ``feats [M, F]`` and ``target [M, T*D]``.

        ``x0`` and ``t`` default to fresh draws (``t`` per :attr:`FlowConfig.time_sampling`);
        pass them to evaluate with fixed noise.
        """
        m = target.shape[0]
        if x0 is None:
            x0 = torch.randn_like(target)
        if t is None:
            t = _sample_time(m, self.cfg.time_sampling, target.device)
        xt = (1 - t[:, None]) * x0 + t[:, None] * target
        cond = self.net.velocity.project_cond(self.net.encoder(feats))
        v = self.net.velocity(xt, t, cond)
        return F.mse_loss(v, target - x0)

    def sample(
        self,
        obs: TensorDictBase,
        n: int,
        *,
        num_steps: int | None = None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """Draw ``n`` chunks per observation: ``obs`` of batch ``[B]`` → ``[B, n, T, D]`` float32.

        The initial noise is scaled by ``self.temperature`` (1.0 unless set at load time).
        The observation is encoded once (``[B]``), its conditioning shared by its ``n`` samples,
        and each of the ``num_steps`` (default: the trained ``cfg.num_steps``) Euler steps is one
        batched evaluation of the velocity field on all ``B*n`` samples
        (:meth:`VelocityField.integrate`). Noise comes per row from the observation's
        ``"noise_seed"`` (:mod:`rl.policies.noise`), else from torch's default generator on the
        policy's device, or from ``generator``. Returned chunks are
        absolute, on the device of the observation's state tensor.
        """
        if not isinstance(n, int) or n < 1:
            raise ValueError(f"n must be a positive integer, got {n!r}")
        steps = self.num_steps if num_steps is None else int(num_steps)
        if steps < 1:
            raise ValueError(f"num_steps must be >= 1, got {steps}")
        state, pose = self._read_obs(obs)
        out_device = obs.get(STATE).device
        b = state.shape[0]
        vf = self.net.velocity
        # no_grad rather than inference_mode: the chunks go on to critics and rerankers, and
        # inference tensors could not be saved for backward or updated in place there.
        with torch.no_grad():
            # W_c c once per observation [B, hidden]; integrate() adds the cached time terms and
            # broadcasts it over the observation's n samples
            cond = vf.project_cond(self.net.encoder(self._features(state, pose)))
            seeds = row_seeds(obs)
            if seeds is None:
                x = torch.randn(b * n, self.chunk_len * self.action_dim, device=self.device, generator=generator)
            else:  # one stream per observation row (rl.policies.noise)
                x = RowNoise(b, seeds, device=self.device).randn(n, self.chunk_len * self.action_dim).reshape(b * n, -1)
            # temperature < 1 starts the flow from narrower noise: samples nearer the modes
            temperature = float(getattr(self, "temperature", 1.0))
            if temperature != 1.0:
                x.mul_(temperature)
            vf.integrate(x, cond, steps)
            pose_rep = pose if pose is None or n == 1 else pose.repeat_interleave(n, dim=0)
            chunk = self.target_to_chunk(x, pose_rep)
        chunk = chunk.reshape(b, n, self.chunk_len, self.action_dim)
        return chunk.to(out_device)

    # ---- persistence ---------------------------------------------------------------------

    def save(self, path: str | os.PathLike[str], *, task: str | None = None) -> None:
        """Write one ``.pt`` file: a dict of tensors and primitives only (``weights_only`` safe).

        Keys: ``format`` (``"chunk-rerank.flow"``), ``format_version``, ``config`` (the
        :class:`FlowConfig` as a dict), ``obs_layout`` (:attr:`layout`), ``normalization``
        (``obs_mean``/``obs_std`` ``[S(+16)]``, ``chunk_mean``/``chunk_std`` ``[T*D]``, in the
        network's target frame), ``weights`` (``FlowNet`` state dict), ``torch_version``.
        ``task`` (default: :attr:`task`) is recorded in ``obs_layout`` so that :meth:`load`
        can refuse a checkpoint trained for another task.
        """
        if task is not None:
            self.task = str(task)
        ckpt = {
            "format": CHECKPOINT_FORMAT,
            "format_version": CHECKPOINT_VERSION,
            "config": dataclasses.asdict(self.cfg),
            "obs_layout": self.layout,
            "normalization": {
                "obs_mean": self.obs_norm.stats()["mean"],
                "obs_std": self.obs_norm.stats()["std"],
                "chunk_mean": self.chunk_norm.stats()["mean"],
                "chunk_std": self.chunk_norm.stats()["std"],
            },
            "weights": {k: v.detach().cpu() for k, v in self.net.state_dict().items()},
            "torch_version": str(torch.__version__),
        }
        path = os.fspath(path)
        parent = os.path.dirname(path)
        if parent:
            os.makedirs(parent, exist_ok=True)
        torch.save(ckpt, path)

    @classmethod
    def load(
        cls,
        path: str | os.PathLike[str],
        expect_layout: Mapping[str, Any] | None = None,
        *,
        device: str = "cpu",
    ) -> "FlowChunkPolicy":
        """Read a checkpoint written by :meth:`save` (``weights_only`` unpickling: safe).

        ``expect_layout`` may hold any of ``state_dim``, ``has_pose``, ``chunk_len``,
        ``action_dim``, ``task``; every field that differs from the checkpoint's ``obs_layout``
        is named, with the saved and the expected value, in one ``ValueError``.
        """
        path = os.fspath(path)
        if not os.path.isfile(path):
            raise FileNotFoundError(f"flow checkpoint {path!r} does not exist")
        try:
            ckpt = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:
            raise ValueError(f"{path!r} is not a readable torch checkpoint: {e}") from e
        if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
            found = ckpt.get("format") if isinstance(ckpt, dict) else type(ckpt).__name__
            raise ValueError(f"{path!r} is not a flow policy checkpoint (format {found!r}, expected {CHECKPOINT_FORMAT!r})")
        if ckpt.get("format_version") != CHECKPOINT_VERSION:
            raise ValueError(
                f"{path!r} has flow checkpoint version {ckpt.get('format_version')!r}; this code reads version "
                f"{CHECKPOINT_VERSION}"
            )
        layout = ckpt["obs_layout"]
        if expect_layout is not None:
            check_layout(layout, expect_layout, source=path)
        cfg = FlowConfig(**ckpt["config"])
        norm = ckpt["normalization"]
        policy = cls(
            cfg,
            state_dim=layout["state_dim"],
            chunk_len=layout["chunk_len"],
            action_dim=layout["action_dim"],
            has_pose=layout["has_pose"],
            task=layout["task"],
            obs_norm=Standardizer.from_stats(norm["obs_mean"], norm["obs_std"]),
            chunk_norm=Standardizer.from_stats(norm["chunk_mean"], norm["chunk_std"]),
        )
        policy.net.load_state_dict(ckpt["weights"])
        return policy.to(resolve_device(device)).eval()


def check_layout(saved: Mapping[str, Any], expected: Mapping[str, Any], *, source: str = "checkpoint") -> None:
    """Raise ``ValueError`` naming each field of ``expected`` whose value differs in ``saved``."""
    unknown = sorted(set(expected) - set(LAYOUT_FIELDS))
    if unknown:
        raise ValueError(f"expect_layout has unknown fields {unknown}; valid fields are {list(LAYOUT_FIELDS)}")
    diffs = [
        f"{name}: saved {saved.get(name)!r}, expected {value!r}"
        for name, value in expected.items()
        if saved.get(name) != value
    ]
    if diffs:
        raise ValueError(f"{source} does not match the expected layout: " + "; ".join(diffs))


def _check_finite(x: torch.Tensor, key: tuple[str, str]) -> None:
    if all_finite(x):
        return
    bad = ~torch.isfinite(x).reshape(x.shape[0], -1).all(dim=-1)
    if bad.any():
        rows = bad.nonzero().flatten()[:8].tolist()
        raise ValueError(f"{key} holds NaN or inf in batch rows {rows}; the observation must be finite")


def _sample_time(m: int, kind: str, device: torch.device, generator: torch.Generator | None = None) -> torch.Tensor:
    if kind == "uniform":
        return torch.rand(m, device=device, generator=generator)
    return torch.sigmoid(torch.randn(m, device=device, generator=generator))


# --------------------------------------------------------------------------------------------
# training


def _decision_tensors(td: TensorDictBase, name: str) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
    """``(state [N, S], pose [N, 16] | None, chunk [N, T, D])`` from decision-level rows."""
    if not isinstance(td, TensorDictBase):
        raise TypeError(f"{name} must be a TensorDict of decision rows, got {type(td).__name__}")
    if td.batch_dims != 1 or td.batch_size[0] < 1:
        raise ValueError(f"{name} must have batch size [N] with N >= 1, got {list(td.batch_size)}")
    keys = td.keys(include_nested=True)
    missing = [k for k in (STATE, CHUNK) if k not in keys]
    if missing:
        raise ValueError(f"{name} lacks {missing}; decision rows need {STATE} [S] and {CHUNK!r} [T, D]")
    state = td.get(STATE).float().cpu()
    chunk = td.get(CHUNK).float().cpu()
    if state.ndim != 2 or chunk.ndim != 3:
        raise ValueError(
            f"{name}: expected {STATE} [N, S] and {CHUNK!r} [N, T, D], got {tuple(state.shape)} and {tuple(chunk.shape)}"
        )
    pose = td.get(POSE).float().cpu() if POSE in keys else None
    if pose is not None and pose.shape != (state.shape[0], POSE_DIM):
        raise ValueError(f"{name}: {POSE} must be [N, {POSE_DIM}], got {tuple(pose.shape)}")
    for key, x in ((STATE, state), (POSE, pose), (CHUNK, chunk)):
        if x is not None and not torch.isfinite(x).all():
            raise ValueError(f"{name}: {key} holds NaN or inf; drop those rows before training")
    return state, pose, chunk


def train_flow(
    cfg: FlowConfig | Mapping[str, Any],
    train_td: TensorDictBase,
    val_td: TensorDictBase | None = None,
    *,
    progress: bool = True,
    task: str = "",
) -> tuple[FlowChunkPolicy, dict[str, Any]]:
    """Fit a :class:`FlowChunkPolicy` on decision-level rows.

    ``train_td`` (and ``val_td``) have batch size ``[N]`` and hold ``("observation",
    "state")`` ``[S]``, ``"chunk"`` ``[T, D]`` and, optionally, ``("observation", "pose")``
    ``[16]`` (used as an input when present in ``train_td``). Normalisation statistics are fitted
    on ``train_td`` only. AdamW on mini-batches of ``cfg.batch_size`` for ``cfg.epochs`` passes.

    The validation loss uses one fixed draw of ``(x0, t)`` per validation row (seeded by
    ``cfg.seed``), so its curve over epochs is not blurred by fresh noise.

    Returns ``(policy, metrics)`` with ``metrics``: ``train_loss`` and ``val_loss`` (per-epoch
    lists; ``val_loss`` empty without ``val_td``), ``initial_val_loss`` (before the first step,
    or ``None``), ``steps``, ``seconds``, ``num_train``, ``num_val``.
    """
    if not isinstance(cfg, FlowConfig):
        cfg = FlowConfig.from_mapping(cfg)
    cfg.validate()
    device = resolve_device(cfg.device)
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)

    state, pose, chunk = _decision_tensors(train_td, "train_td")
    has_pose = pose is not None
    n_rows, chunk_len, action_dim = chunk.shape
    if cfg.target_frame == "delta" and not (has_pose and action_dim == POSE_DIM):
        raise ValueError(
            "target_frame='delta' needs pose chunks (action_dim=16) and ('observation', 'pose') in train_td, got "
            f"action_dim={action_dim}, has_pose={has_pose}; use target_frame='absolute'"
        )
    feats = torch.cat([state, pose], -1) if has_pose else state
    raw_target = _positions_to_delta(chunk, pose, -1.0) if cfg.target_frame == "delta" else chunk  # type: ignore[arg-type]
    policy = FlowChunkPolicy(
        cfg,
        state_dim=state.shape[1],
        chunk_len=chunk_len,
        action_dim=action_dim,
        has_pose=has_pose,
        task=task,
        obs_norm=Standardizer.fit(feats),
        chunk_norm=Standardizer.fit(raw_target.reshape(n_rows, -1)),
    ).to(device)
    x_train = policy._features(state.to(device), None if pose is None else pose.to(device))
    y_train = policy.chunk_to_target(chunk.to(device), None if pose is None else pose.to(device))

    val = None
    if val_td is not None:
        v_state, v_pose, v_chunk = _decision_tensors(val_td, "val_td")
        if v_state.shape[1] != state.shape[1] or v_chunk.shape[1:] != chunk.shape[1:]:
            raise ValueError(
                f"val_td layout (state {v_state.shape[1]}, chunk {tuple(v_chunk.shape[1:])}) differs from train_td "
                f"(state {state.shape[1]}, chunk {tuple(chunk.shape[1:])})"
            )
        if has_pose and v_pose is None:
            raise ValueError(f"train_td has {POSE} but val_td does not")
        v_pose_d = None if v_pose is None else v_pose.to(device)
        vx = policy._features(v_state.to(device), v_pose_d)
        vy = policy.chunk_to_target(v_chunk.to(device), v_pose_d)
        vgen = torch.Generator().manual_seed(cfg.seed + 1)
        v_x0 = torch.randn(vy.shape, generator=vgen).to(device)
        v_t = _sample_time(vy.shape[0], cfg.time_sampling, torch.device("cpu"), vgen).to(device)
        val = (vx, vy, v_x0, v_t)

    def val_loss() -> float:
        assert val is not None
        policy.eval()
        with torch.no_grad():
            losses = [
                policy.flow_loss(val[0][i : i + 4096], val[1][i : i + 4096], val[2][i : i + 4096], val[3][i : i + 4096])
                * min(4096, val[1].shape[0] - i)
                for i in range(0, val[1].shape[0], 4096)
            ]
        policy.train()
        return float(sum(losses) / val[1].shape[0])

    opt = torch.optim.AdamW(policy.net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    batch = min(cfg.batch_size, n_rows)
    steps_per_epoch = math.ceil(n_rows / batch)
    metrics: dict[str, Any] = {
        "train_loss": [],
        "val_loss": [],
        "initial_val_loss": val_loss() if val is not None else None,
        "steps": 0,
        "num_train": n_rows,
        "num_val": 0 if val is None else val[1].shape[0],
    }
    start = time.perf_counter()
    running = None
    bar = tqdm(total=cfg.epochs * steps_per_epoch, desc="train flow", disable=not progress, dynamic_ncols=True)
    policy.train()
    for epoch in range(cfg.epochs):
        perm = torch.randperm(n_rows, generator=gen).to(device)
        total = 0.0
        for i in range(steps_per_epoch):
            idx = perm[i * batch : (i + 1) * batch]
            loss = policy.flow_loss(x_train[idx], y_train[idx])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.grad_clip > 0:
                nn.utils.clip_grad_norm_(policy.net.parameters(), cfg.grad_clip)
            opt.step()
            value = loss.item()
            total += value * idx.shape[0]
            running = value if running is None else 0.98 * running + 0.02 * value
            metrics["steps"] += 1
            bar.update(1)
            bar.set_postfix(epoch=epoch + 1, loss=f"{running:.4f}", refresh=False)
        metrics["train_loss"].append(total / n_rows)
        if val is not None:
            metrics["val_loss"].append(val_loss())
            bar.set_postfix(epoch=epoch + 1, loss=f"{running:.4f}", val=f"{metrics['val_loss'][-1]:.4f}")
    bar.close()
    metrics["seconds"] = time.perf_counter() - start
    return policy.eval(), metrics
