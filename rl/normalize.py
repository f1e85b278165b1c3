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

from dataclasses import dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class Moments:
    """Count ``n``, mean ``mu`` and population variance ``var`` (float64) of a set of rows of one
    feature shape: what a stream of chunks is reduced to before a normaliser sees it.

    ``a.merge(b)`` is Chan et al.'s parallel combination (the module docstring's update), so
    ``Moments.of(x1).merge(Moments.of(x2))`` equals ``Moments.of(cat(x1, x2))`` up to float64
    rounding (~1e-16 relative), far below the float32 the normaliser stores.
    """

    count: int
    mean: torch.Tensor
    var: torch.Tensor

    @classmethod
    @torch.no_grad()
    def of(cls, x: torch.Tensor, shape: tuple[int, ...]) -> "Moments":
        """The moments of a batch ``[..., *shape]``, computed in float64."""
        if tuple(x.shape[x.dim() - len(shape) :]) != tuple(shape):
            raise ValueError(f"normaliser expects trailing shape {list(shape)}, got {list(x.shape)}")
        flat = x.detach().reshape(-1, *shape).to(torch.float64)
        if flat.shape[0] == 0:
            zeros = torch.zeros(shape, dtype=torch.float64)
            return cls(0, zeros, zeros)
        return cls(int(flat.shape[0]), flat.mean(0), flat.var(0, correction=0))

    def merge(self, other: "Moments") -> "Moments":
        """The moments of both sets: ``mu = mu_a + delta m_b / n``, ``var = (n_a var_a + n_b var_b
        + delta^2 n_a n_b / n) / n`` with ``delta = mu_b - mu_a``, ``n = n_a + n_b``."""
        if other.count == 0:
            return self
        if self.count == 0:
            return other
        n = self.count + other.count
        delta = other.mean - self.mean
        mean = self.mean + delta * (other.count / n)
        var = (self.count * self.var + other.count * other.var + delta.square() * (self.count * other.count / n)) / n
        return Moments(n, mean, var)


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
        self.update_moments(Moments.of(x, self.shape))

    @torch.no_grad()
    def update_moments(self, batch: "Moments | None") -> None:
        """Fold a batch summarised by its :class:`Moments` into the statistics (Chan's update of the
        module docstring); ``update(x)`` is ``update_moments(Moments.of(x, shape))``, so moments
        accumulated over a stream of chunks and folded in once give what one ``update`` of the
        whole stream gives, up to float64 rounding of the merge."""
        if batch is None or batch.count == 0:
            return
        if tuple(batch.mean.shape) != self.shape:
            raise ValueError(f"normaliser expects moments of shape {list(self.shape)}, got {list(batch.mean.shape)}")
        m, mu_b, var_b = batch.count, batch.mean, batch.var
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
