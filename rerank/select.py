"""Selectors: pick one candidate per batch element from the critic's ``(mean, std)`` scores.

- ``argmax``:  i* = argmax_i mean_i  (ties go to the lowest index, as ``torch.argmax``)
- ``softmax``: i* ~ Categorical(softmax(mean / temperature)); temperature 0 is argmax. Drawn by
  inverting the CDF at one uniform ``u`` per row, ``i* = min{i : sum_{j<=i} p_j > u}``, with ``u``
  from a :class:`~rl.policies.noise.RowNoise` (per-row streams) or a ``torch.Generator``
- ``lcb``:     i* = argmax_i (mean_i − kappa · std_i), pessimism under ensemble disagreement
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from rl.policies.noise import RowNoise


def _check(mean: torch.Tensor, std: torch.Tensor) -> None:
    if mean.dim() != 2 or mean.shape != std.shape:
        raise ValueError(f"selector needs mean and std of equal shape [B, n]; got {tuple(mean.shape)} and {tuple(std.shape)}")


@dataclass
class ArgmaxSelector:
    name: str = "argmax"

    def __call__(self, mean: torch.Tensor, std: torch.Tensor, generator: torch.Generator | RowNoise | None = None) -> torch.Tensor:
        _check(mean, std)
        return mean.argmax(-1)


@dataclass
class SoftmaxSelector:
    temperature: float = 0.1
    name: str = "softmax"

    def __post_init__(self):
        if self.temperature < 0:
            raise ValueError(f"softmax temperature must be >= 0, got {self.temperature}")

    def __call__(self, mean: torch.Tensor, std: torch.Tensor, generator: torch.Generator | RowNoise | None = None) -> torch.Tensor:
        _check(mean, std)
        if self.temperature == 0:
            return mean.argmax(-1)
        probs = torch.softmax(mean.double() / self.temperature, dim=-1)
        noise = generator if isinstance(generator, RowNoise) else RowNoise(mean.shape[0], None, generator)
        u = noise.rand(1, dtype=torch.float64).to(probs.device)  # [B, 1]
        cdf = probs.cumsum(-1)
        return torch.searchsorted(cdf, u * cdf[:, -1:], right=True).squeeze(-1).clamp_max(mean.shape[-1] - 1)


@dataclass
class LCBSelector:
    kappa: float = 1.0
    name: str = "lcb"

    def __call__(self, mean: torch.Tensor, std: torch.Tensor, generator: torch.Generator | RowNoise | None = None) -> torch.Tensor:
        _check(mean, std)
        return (mean - self.kappa * std).argmax(-1)


SELECTORS = {"argmax": ArgmaxSelector, "softmax": SoftmaxSelector, "lcb": LCBSelector}


def make_selector(name: str = "argmax", **kwargs):
    if name not in SELECTORS:
        raise ValueError(f"unknown selector {name!r}; valid: {sorted(SELECTORS)}")
    return SELECTORS[name](**kwargs)
