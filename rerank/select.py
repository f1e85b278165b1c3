"""Selectors: pick one candidate per batch element from the critic's ``(mean, std)`` scores.

- ``argmax``:  i* = argmax_i mean_i  (ties go to the lowest index, as ``torch.argmax``)
- ``softmax``: i* ~ Categorical(softmax(mean / temperature)); temperature 0 is argmax. Drawn by
  inverting the CDF at one uniform ``u`` per row, ``i* = min{i : sum_{j<=i} p_j > u}``, with ``u``
  from a :class:`~rl.policies.noise.RowNoise` (per-row streams) or a ``torch.Generator``
- ``lcb``:     i* = argmax_i (mean_i − kappa · std_i), pessimism under ensemble disagreement
- ``safe``:    the critic's argmax only where it is confidently better than the base's own choice,
  candidate 0 (the draw the base itself would execute, or its mode with ``include_mode``)::

      a = argmax_i mean_i,   Δ = mean_a − mean_0,   σ_Δ = std_k(Q_k(a) − Q_k(0))
      i* = a  if  Δ > kappa · σ_Δ + margin,  else 0

  with ``mode_kappa`` in place of ``kappa`` where candidate 0 is the base's mode: the mode is the
  base's own best guess, not one of its draws, and the argmax of N noisy scores beats it by the
  largest of N errors (Reacher, SAC, the default critic, with the mode among 16 samples: at
  ``kappa`` 1 the critic overruled the mode at 75% of decisions and lost 0.23 [0.06, 0.40] in
  return against the mode alone; at 4 it kept the mode at 87% and gained +0.05 [−0.03, +0.12];
  +0.04 [−0.03, +0.11] on 100 other starts)

  and, with ``gate`` (default), candidate 0 at every decision for a critic whose within-state
  estimate (``rerank-train-critic``, saved in its checkpoint) showed it no better than a random
  pick: an ensemble trained on too little data can agree with itself on which chunk is better
  and still be wrong (Reacher, SAC, a critic on 400 episodes: argmax and the rule above both
  lost 0.3 in return), and that estimate is the evidence the decisions themselves cannot give.

  ``σ_Δ`` is the ensemble's disagreement about the *difference* (members' values ``Q_k``, when
  the critic gives them); without members it is bounded by ``sqrt(std_a² + std_0²)`` (the
  difference of two independent estimates; members that agree on a state's level only make the
  true spread of the difference smaller, so the bound is the cautious side).

Every selector has ``decide(mean, std, generator, members) -> (index, kept_base)``: ``kept_base``
marks the rows where ``safe`` overruled the critic and executed candidate 0 (always ``False``
for the others). ``__call__`` returns the index alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from rl.policies.noise import RowNoise


def _check(mean: torch.Tensor, std: torch.Tensor) -> None:
    if mean.dim() != 2 or mean.shape != std.shape:
        raise ValueError(f"selector needs mean and std of equal shape [B, n]; got {tuple(mean.shape)} and {tuple(std.shape)}")


class _Selector:
    """What every selector shares: ``decide`` in terms of ``__call__`` (nothing is ever overruled)."""

    #: whether ``decide`` reads the ensemble members' values (the policy computes them only then)
    uses_members = False

    def decide(
        self,
        mean: torch.Tensor,
        std: torch.Tensor,
        generator: torch.Generator | RowNoise | None = None,
        members: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        idx = self(mean, std, generator)
        return idx, torch.zeros_like(idx, dtype=torch.bool)


@dataclass
class ArgmaxSelector(_Selector):
    name: str = "argmax"

    def __call__(
        self, mean: torch.Tensor, std: torch.Tensor, generator: torch.Generator | RowNoise | None = None
    ) -> torch.Tensor:
        _check(mean, std)
        return mean.argmax(-1)


@dataclass
class SoftmaxSelector(_Selector):
    temperature: float = 0.1
    name: str = "softmax"

    def __post_init__(self):
        if self.temperature < 0:
            raise ValueError(f"softmax temperature must be >= 0, got {self.temperature}")

    def __call__(
        self, mean: torch.Tensor, std: torch.Tensor, generator: torch.Generator | RowNoise | None = None
    ) -> torch.Tensor:
        _check(mean, std)
        if self.temperature == 0:
            return mean.argmax(-1)
        probs = torch.softmax(mean.double() / self.temperature, dim=-1)
        noise = generator if isinstance(generator, RowNoise) else RowNoise(mean.shape[0], None, generator)
        u = noise.rand(1, dtype=torch.float64).to(probs.device)  # [B, 1]
        cdf = probs.cumsum(-1)
        return torch.searchsorted(cdf, u * cdf[:, -1:], right=True).squeeze(-1).clamp_max(mean.shape[-1] - 1)


@dataclass
class LCBSelector(_Selector):
    kappa: float = 1.0
    name: str = "lcb"

    def __call__(
        self, mean: torch.Tensor, std: torch.Tensor, generator: torch.Generator | RowNoise | None = None
    ) -> torch.Tensor:
        _check(mean, std)
        return (mean - self.kappa * std).argmax(-1)


@dataclass
class SafeSelector(_Selector):
    """Candidate 0 (the base's own choice) unless the critic's argmax beats it by more than the
    ensemble's disagreement about the difference (module doc); ``margin`` is an extra absolute
    advantage required, in return units."""

    kappa: float = 1.0
    margin: float = 0.0
    #: the kappa where candidate 0 is the base's mode (``include_mode``), not one of its draws
    mode_kappa: float = 4.0
    #: execute candidate 0 everywhere for a critic whose saved within-state estimate showed it no
    #: better than random (:func:`rl.critics.within_state.trusted`; the reranked policy applies it)
    gate: bool = True
    name: str = "safe"
    uses_members = True

    def __post_init__(self):
        if self.kappa < 0 or self.margin < 0 or self.mode_kappa < 0:
            raise ValueError(
                f"safe selector needs kappa, mode_kappa and margin >= 0, got kappa={self.kappa}, "
                f"mode_kappa={self.mode_kappa}, margin={self.margin}"
            )

    def __call__(
        self, mean: torch.Tensor, std: torch.Tensor, generator: torch.Generator | RowNoise | None = None
    ) -> torch.Tensor:
        return self.decide(mean, std, generator)[0]

    def decide(
        self,
        mean: torch.Tensor,
        std: torch.Tensor,
        generator: torch.Generator | RowNoise | None = None,
        members: torch.Tensor | None = None,
        base_is_mode: bool = False,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``base_is_mode``: candidate 0 is the base's mode, so ``mode_kappa`` applies."""
        _check(mean, std)
        kappa = self.mode_kappa if base_is_mode else self.kappa
        rows = torch.arange(mean.shape[0], device=mean.device)
        best = mean.argmax(-1)
        advantage = mean[rows, best] - mean[:, 0]
        if members is not None:  # [K, B, n]: each member's own difference between the pick and candidate 0
            if members.dim() != 3 or tuple(members.shape[1:]) != tuple(mean.shape):
                raise ValueError(f"members must be [K, B, n] with [B, n] = {tuple(mean.shape)}, got {tuple(members.shape)}")
            diff = members[:, rows, best] - members[:, :, 0]  # [K, B]
            spread = diff.std(0, correction=0)
        else:
            spread = (std[rows, best].square() + std[:, 0].square()).sqrt()
        take = (best != 0) & (advantage > kappa * spread + self.margin)
        idx = torch.where(take, best, torch.zeros_like(best))
        return idx, (best != 0) & ~take


def make_selector(name: str = "argmax", **kwargs):
    """The selector registered as ``name`` (:data:`rerank.parts.SELECTORS`) with its settings."""
    from rerank.parts import SELECTORS

    if name not in SELECTORS:
        raise ValueError(f"unknown selector {name!r}; valid: {sorted(SELECTORS.names())}")
    return SELECTORS.get(name).build(**kwargs)
