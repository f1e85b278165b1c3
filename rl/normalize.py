"""Running mean / standard deviation normaliser, saved with the critic.

For a stream of batches ``x_1, x_2, ...`` of a feature of shape ``shape`` it keeps the count
``n``, mean ``mu`` and variance ``var`` of everything seen, merging a new batch ``b`` (count
``m``, mean ``mu_b``, variance ``var_b``) with Chan et al.'s parallel update::

    delta = mu_b - mu
    mu'   = mu + delta * m / (n + m)
    var'  = (n var + m var_b + delta^2 n m / (n + m)) / (n + m)

and maps ``x -> (x - mu) / sigma``. A dimension whose standard deviation is below ``min_std`` (a
constant feature, e.g. a quaternion component that never moves in the data) gets ``sigma = 1``:
it is centred but not blown up, so an unseen value at test time stays finite.
"""

from __future__ import annotations

import torch
from torch import nn


class RunningNormalizer(nn.Module):
    """Per-dimension standardisation with statistics accumulated by :meth:`update`.

    Buffers (all saved in the checkpoint): ``count`` (float64 scalar), ``mean``, ``var`` and the
    derived ``std`` (float32, shape ``shape``).
    """

    count: torch.Tensor
    mean: torch.Tensor
    var: torch.Tensor
    std: torch.Tensor

    def __init__(self, shape: int | tuple[int, ...], *, min_std: float = 1e-4) -> None:
        super().__init__()
        self.shape = (shape,) if isinstance(shape, int) else tuple(shape)
        self.min_std = float(min_std)
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("mean", torch.zeros(self.shape))
        self.register_buffer("var", torch.ones(self.shape))
        self.register_buffer("std", torch.ones(self.shape))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        """Fold a batch ``[..., *shape]`` into the statistics."""
        if tuple(x.shape[x.dim() - len(self.shape):]) != self.shape:
            raise ValueError(f"normaliser expects trailing shape {list(self.shape)}, got {list(x.shape)}")
        flat = x.detach().reshape(-1, *self.shape).to(torch.float64)
        m = flat.shape[0]
        if m == 0:
            return
        mu_b = flat.mean(0)
        var_b = flat.var(0, correction=0)
        n = self.count.item()
        mu = self.mean.to(torch.float64)
        var = self.var.to(torch.float64) if n > 0 else torch.zeros_like(var_b)
        total = n + m
        delta = mu_b - mu
        new_mean = mu + delta * (m / total)
        new_var = (n * var + m * var_b + delta.square() * (n * m / total)) / total
        self.count.fill_(total)
        self.mean.copy_(new_mean)
        self.var.copy_(new_var)
        std = new_var.sqrt()
        self.std.copy_(torch.where(std < self.min_std, torch.ones_like(std), std))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``(x - mean) / std``."""
        return (x - self.mean) / self.std

    normalize = forward

    def denormalize(self, y: torch.Tensor) -> torch.Tensor:
        """``y * std + mean``, the inverse of :meth:`forward`."""
        return y * self.std + self.mean

    def stats(self) -> dict[str, torch.Tensor]:
        """The saved statistics, by name."""
        return {k: v.detach().clone() for k, v in self.state_dict().items()}

    def extra_repr(self) -> str:
        return f"shape={list(self.shape)}, count={int(self.count.item())}"
