"""The flow policy's network: an observation encoder and the velocity field ``v_theta(x_t, t, c)``."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from rl.policies.flow.config import FlowConfig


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
