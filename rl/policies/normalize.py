"""Per-feature standardisation, fitted once on training data and stored with a checkpoint.

.. math::

    \\hat x = (x - \\mu) / \\max(\\sigma, \\sigma_{\\min}), \\qquad
    x = \\hat x \\cdot \\max(\\sigma, \\sigma_{\\min}) + \\mu

The floor :data:`STD_FLOOR` keeps features that are constant in the data (a parked arm, a
fixed gripper) from dividing by zero; such a feature standardises to ``0`` and de-standardises
back to its constant.
"""

from __future__ import annotations

import torch
from torch import nn

STD_FLOOR = 1e-4
"""Smallest standard deviation a feature is divided by (in the feature's own units)."""


class Standardizer(nn.Module):
    """Holds ``mean`` and ``std`` of shape ``[F]`` as buffers (so they follow ``.to(device)``).

    Build it with :meth:`fit` on a ``[N, F]`` tensor, or from saved stats with
    :meth:`from_stats`. ``forward`` standardises the last dimension, ``inverse`` undoes it.
    """

    mean: torch.Tensor
    std: torch.Tensor

    def __init__(self, dim: int) -> None:
        super().__init__()
        if dim < 1:
            raise ValueError(f"Standardizer needs a feature dimension >= 1, got {dim}")
        self.dim = dim
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))

    @classmethod
    def fit(cls, x: torch.Tensor) -> "Standardizer":
        """Mean and (population) standard deviation over the rows of ``x`` ``[N, F]``."""
        if x.ndim != 2 or x.shape[0] < 1:
            raise ValueError(f"Standardizer.fit expects a [N, F] tensor with N >= 1, got shape {tuple(x.shape)}")
        if not torch.isfinite(x).all():
            raise ValueError("Standardizer.fit: the data holds NaN or inf; clean it before fitting")
        x = x.detach().to(torch.float64)
        out = cls(x.shape[1])
        out.mean.copy_(x.mean(0).float())
        out.std.copy_(x.std(0, correction=0).clamp_min(STD_FLOOR).float())
        return out

    @classmethod
    def from_stats(cls, mean: torch.Tensor, std: torch.Tensor) -> "Standardizer":
        """Rebuild from stored ``mean`` and ``std`` (both ``[F]``)."""
        if mean.shape != std.shape or mean.ndim != 1:
            raise ValueError(
                f"Standardizer.from_stats needs mean and std of the same shape [F], got {tuple(mean.shape)} "
                f"and {tuple(std.shape)}"
            )
        out = cls(mean.shape[0])
        out.mean.copy_(mean.float())
        out.std.copy_(std.float().clamp_min(STD_FLOOR))
        return out

    def stats(self) -> dict[str, torch.Tensor]:
        """``{"mean": [F], "std": [F]}`` on the CPU, for a checkpoint."""
        return {"mean": self.mean.detach().cpu().clone(), "std": self.std.detach().cpu().clone()}

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std

    def inverse(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.std + self.mean
