"""The flow policy's network: a residual MLP over the flattened chunk, FiLM-conditioned on the
observation and the flow time (as Diffusion Policy conditions its U-Net, Chi et al. 2023).

For a noisy chunk ``x_t [M, F]`` (``F = T * D``, standardised), the time ``t`` and the observation
features ``o [B, O]`` (``M = B * n``: ``n`` samples per observation)::

    c        = SiLU(E(o) + W_t emb(t))                       [B, H]  once per observation and step
    h_0      = W_in x_t                                      [M, H]
    h_{i+1}  = h_i + W_2 SiLU(W_1 (LN(h_i) (1 + g_i) + b_i))     (g_i, b_i) = F_i(c)
    output   = W_out LN(h_L)                                 [M, F]

The conditioning and the FiLM parameters are computed per observation (``[B, ...]``) and shared by
its ``n`` samples, so drawing more candidates costs only the ``[M, H]`` products.

:meth:`ChunkDenoiser.integrate` runs all ``K`` Euler steps of sampling without autograd: the
time terms of every step, and every block's FiLM parameters at every step, are computed in one
batched product each before the loop (``[K * B, H]`` rows instead of ``K`` calls of ``[B, H]``);
inside it every product is an ``addmm`` on weights transposed once and kept contiguous (for the
few rows of sampling, the BLAS kernel on a transposed view is about twice as slow) and the
samples of one observation share its parameters by broadcasting, not by copies. Same network,
same steps: the same chunks up to float rounding (tested against the plain loop).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


class SinusoidalTimeEmbedding(nn.Module):
    """``t in [0, 1]`` -> ``[sin(2 pi f_i t), cos(2 pi f_i t)]`` with ``f_i`` log-spaced in [1, 500]."""

    freqs: torch.Tensor

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.register_buffer("freqs", 2 * math.pi * torch.logspace(0, math.log10(500.0), dim // 2), persistent=False)

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        a = t.reshape(-1, 1) * self.freqs
        return torch.cat([a.sin(), a.cos()], dim=-1)


class FiLMBlock(nn.Module):
    """``h + W_2 SiLU(W_1 (LN(h) (1 + g) + b))`` with ``(g, b)`` a linear map of the conditioning."""

    def __init__(self, hidden: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(hidden, elementwise_affine=False)
        self.film = nn.Linear(hidden, 2 * hidden)
        self.fc1 = nn.Linear(hidden, hidden)
        self.fc2 = nn.Linear(hidden, hidden)
        nn.init.zeros_(self.fc2.weight)  # each block starts as the identity: a stable deep start
        nn.init.zeros_(self.fc2.bias)

    def modulation(self, cond: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(1 + g, b)`` of a conditioning ``[B, H]``."""
        g, b = self.film(cond).chunk(2, dim=-1)
        return 1.0 + g, b

    def forward(self, h: torch.Tensor, scale: torch.Tensor, shift: torch.Tensor) -> torch.Tensor:
        return h + self.fc2(F.silu(self.fc1(self.norm(h) * scale + shift)))


class ChunkDenoiser(nn.Module):
    """``f(x_t, t, o)``: the clean chunk or the velocity (see :class:`~rl.policies.flow.config.FlowConfig`)."""

    def __init__(self, flat_dim: int, obs_dim: int, hidden: int, blocks: int, time_dim: int) -> None:
        super().__init__()
        self.obs_encoder = nn.Sequential(nn.Linear(obs_dim, hidden), nn.SiLU(), nn.Linear(hidden, hidden))
        self.time_embedding = SinusoidalTimeEmbedding(time_dim)
        self.time_proj = nn.Linear(time_dim, hidden)
        self.inp = nn.Linear(flat_dim, hidden)
        self.blocks = nn.ModuleList(FiLMBlock(hidden) for _ in range(blocks))
        self.out_norm = nn.LayerNorm(hidden, elementwise_affine=False)
        self.out = nn.Linear(hidden, flat_dim)

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        """``E(o)``: observation features ``[B, O]`` -> ``[B, H]`` (computed once per decision)."""
        return self.obs_encoder(obs)

    def modulations(self, encoded: torch.Tensor, t: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Every block's ``(1 + g, b)`` for encoded observations ``[B, H]`` at times ``t`` (``[B]`` or ``[1]``)."""
        cond = F.silu(encoded + self.time_proj(self.time_embedding(t)))
        return [block.modulation(cond) for block in self.blocks]

    def forward(self, x: torch.Tensor, modulations: list[tuple[torch.Tensor, torch.Tensor]], repeats: int = 1) -> torch.Tensor:
        """``x [B * repeats, F]`` (``repeats`` consecutive rows per observation) -> ``[B * repeats, F]``."""
        h = self.inp(x)
        for block, (scale, shift) in zip(self.blocks, modulations):
            if repeats > 1:
                scale, shift = scale.repeat_interleave(repeats, 0), shift.repeat_interleave(repeats, 0)
            h = block(h, scale, shift)
        return self.out(self.out_norm(h))

    @torch.no_grad()
    def integrate(self, x: torch.Tensor, encoded: torch.Tensor, n: int, steps: int, sample_prediction: bool) -> torch.Tensor:
        """``steps`` Euler steps from ``x [B * n, F]`` for encoded observations ``[B, H]`` (the
        sampling loop of :meth:`~rl.policies.flow.policy.FlowChunkPolicy.integrate`, fast)."""
        b, hidden = encoded.shape
        w_in, b_in, blocks, (w_out, b_out) = self._packed()
        ts = torch.arange(steps, device=x.device, dtype=x.dtype) / steps
        cond = F.silu(encoded.unsqueeze(0) + self.time_proj(self.time_embedding(ts)).unsqueeze(1))  # [K, B, H]
        flat_cond = cond.reshape(steps * b, hidden)
        films = [(blk.film(flat_cond).view(steps, b, 1, 2 * hidden)) for blk in self.blocks]  # [K, B, 1, 2H]
        x = x.clone()
        for k in range(steps):
            h = torch.addmm(b_in, x, w_in)
            for (w1, b1, w2, b2), film in zip(blocks, films):
                g, shift = film[k].chunk(2, dim=-1)  # [B, 1, H] each, broadcast over the n samples
                y = F.layer_norm(h, (hidden,)).view(b, n, hidden)
                y = torch.addcmul(shift, y, g + 1.0).view(b * n, hidden)
                y = F.silu(torch.addmm(b1, y, w1), inplace=True)
                h = torch.addmm(h, y, w2).add_(b2)
            out = torch.addmm(b_out, F.layer_norm(h, (hidden,)), w_out)
            if sample_prediction:  # x + (x_hat_1 - x) / (K - k)
                x.mul_(1.0 - 1.0 / (steps - k)).add_(out, alpha=1.0 / (steps - k))
            else:
                x.add_(out, alpha=1.0 / steps)
        return x

    def _packed(self):
        """Transposed, contiguous copies of the weights the sampling loop multiplies by, cached
        until any of them changes (an optimiser step or ``load_state_dict`` bumps its version)."""
        layers = [self.inp, self.out] + [lin for blk in self.blocks for lin in (blk.fc1, blk.fc2)]
        key = tuple((lin.weight.data_ptr(), lin.weight._version, lin.bias._version) for lin in layers)
        if getattr(self, "_pack_key", None) != key:
            t = lambda lin: (lin.weight.detach().t().contiguous(), lin.bias.detach())  # noqa: E731
            blocks = [(*t(blk.fc1), *t(blk.fc2)) for blk in self.blocks]
            self._pack = (*t(self.inp), blocks, t(self.out))
            self._pack_key = key
        return self._pack
