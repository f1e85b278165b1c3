"""Value regression losses: squared error and the HL-Gauss histogram loss.

HL-Gauss (Farebrother et al. 2024, "Stop Regressing"): the value is represented by a categorical
distribution over ``m`` bins of equal width ``w`` spanning ``[v_min, v_max]``, edges
``e_0 = v_min < e_1 < ... < e_m = v_max`` and centres ``c_i = (e_i + e_{i+1}) / 2``. A scalar
target ``y`` becomes the histogram of a Gaussian ``N(y, sigma^2)`` with ``sigma = 0.75 w``,
truncated to the support::

    p_i(y) = (Phi((e_{i+1} - y) / sigma) - Phi((e_i - y) / sigma)) / (Phi((e_m - y) / sigma) - Phi((e_0 - y) / sigma))

and the network's logits ``l`` are trained by cross-entropy ``L = -sum_i p_i(y) log softmax(l)_i``.
The prediction is the expectation under the softmax, ``v = sum_i softmax(l)_i c_i``. With
``sigma = 0`` the target is the classic *two-hot* vector: the mass of ``y`` split linearly between
its two nearest centres. Targets are clipped to ``[v_min, v_max]`` first, so that the truncated
Gaussian is never all outside the support.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


def squared_error(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Element-wise ``(pred - target)^2`` (reduce it yourself; ensembles weight rows per member)."""
    return (pred - target).square()


def value_range(returns: torch.Tensor, margin: float = 0.1) -> tuple[float, float]:
    """HL-Gauss support from training returns: ``[min - margin * span, max + margin * span]``.

    A degenerate range (every return equal) is widened by 1 on each side.
    """
    if returns.numel() == 0:
        raise ValueError("value_range needs at least one return")
    if not torch.isfinite(returns).all():
        raise ValueError("value_range: returns contain NaN or inf")
    lo, hi = float(returns.min()), float(returns.max())
    span = hi - lo
    pad = margin * span if span > 0 else 1.0
    return lo - pad, hi + pad


class HLGauss(nn.Module):
    """HL-Gauss histogram loss and its value readout over ``num_bins`` bins on ``[v_min, v_max]``.

    Args:
        num_bins: ``m``.
        v_min, v_max: the support (can be reset from data with :meth:`set_range`).
        sigma_ratio: Gaussian width in bin widths (0.75 in the paper); ``0`` gives two-hot targets.
    """

    edges: torch.Tensor
    centers: torch.Tensor
    sigma: torch.Tensor

    def __init__(self, num_bins: int, v_min: float = 0.0, v_max: float = 1.0, sigma_ratio: float = 0.75) -> None:
        super().__init__()
        if num_bins < 2:
            raise ValueError(f"HL-Gauss needs num_bins >= 2, got {num_bins}")
        if sigma_ratio < 0:
            raise ValueError(f"HL-Gauss sigma_ratio must be >= 0, got {sigma_ratio}")
        self.num_bins = num_bins
        self.sigma_ratio = float(sigma_ratio)
        self.register_buffer("edges", torch.zeros(num_bins + 1))
        self.register_buffer("centers", torch.zeros(num_bins))
        self.register_buffer("sigma", torch.zeros(()))
        self.set_range(v_min, v_max)

    @torch.no_grad()
    def set_range(self, v_min: float, v_max: float) -> None:
        if not v_max > v_min:
            raise ValueError(f"HL-Gauss needs v_max > v_min, got [{v_min}, {v_max}]")
        edges = torch.linspace(v_min, v_max, self.num_bins + 1, dtype=torch.float64)
        self.edges.copy_(edges)
        self.centers.copy_((edges[:-1] + edges[1:]) / 2)
        self.sigma.fill_(self.sigma_ratio * (v_max - v_min) / self.num_bins)

    @property
    def v_min(self) -> float:
        return float(self.edges[0])

    @property
    def v_max(self) -> float:
        return float(self.edges[-1])

    def target_probs(self, y: torch.Tensor) -> torch.Tensor:
        """Histogram targets ``p(y)``: ``[...] -> [..., num_bins]``, rows sum to 1."""
        y = y.clamp(self.edges[0], self.edges[-1]).unsqueeze(-1)
        if self.sigma_ratio == 0:
            return self._two_hot(y)
        cdf = 0.5 * (1.0 + torch.erf((self.edges - y) / (self.sigma * math.sqrt(2.0))))
        mass = cdf[..., 1:] - cdf[..., :-1]
        return mass / (cdf[..., -1:] - cdf[..., :1])

    def _two_hot(self, y: torch.Tensor) -> torch.Tensor:
        c = self.centers
        y = y.clamp(c[0], c[-1])
        upper = torch.searchsorted(c, y.contiguous(), right=False).clamp(1, self.num_bins - 1)
        lower = upper - 1
        w_up = (y - c[lower]) / (c[upper] - c[lower])
        probs = torch.zeros(*y.shape[:-1], self.num_bins, dtype=y.dtype, device=y.device)
        probs.scatter_(-1, lower, 1.0 - w_up)
        probs.scatter_add_(-1, upper, w_up)
        return probs

    def loss(self, logits: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Element-wise cross-entropy ``-sum_i p_i(y) log softmax(logits)_i``.

        ``logits [..., num_bins]`` and ``y`` broadcast (e.g. ``[K, N, m]`` logits of K ensemble
        members against ``[N]`` targets, whose histograms are then computed once).
        """
        if logits.shape[-1] != self.num_bins:
            raise ValueError(f"HL-Gauss expects {self.num_bins} logits, got {logits.shape[-1]}")
        return -(self.target_probs(y) * F.log_softmax(logits, dim=-1)).sum(-1)

    def value(self, logits: torch.Tensor) -> torch.Tensor:
        """Expected value under the softmax: ``sum_i softmax(logits)_i c_i``."""
        return torch.softmax(logits, dim=-1) @ self.centers

    def extra_repr(self) -> str:
        return f"num_bins={self.num_bins}, range=[{self.v_min:.4g}, {self.v_max:.4g}], sigma_ratio={self.sigma_ratio}"
