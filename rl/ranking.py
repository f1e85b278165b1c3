"""Within-state ranking measures: how well a critic orders the candidates of one state.

Each takes 2-D ``[M, N]`` arrays (M saved states, N candidate chunks each): the critic's
predictions and the ground truth (the mean return of the candidate's rollouts from that state).
The conventions on inputs are those of :mod:`rl.metrics`. Used by ``rerank-train-critic``'s
within-state estimate (:mod:`rl.critics.within_state`) and ``rerank-eval``'s branched mode
(re-exported by :mod:`rerank.metrics`).
"""

from __future__ import annotations

import math

import numpy as np
from scipy import stats

from rl.metrics import ArrayLike, as_float, is_constant, same_length

__all__ = ["bootstrap_interval", "ranking_intervals", "regret_ratio", "top1_agreement", "within_state_spearman"]


def _as_grid(pred: ArrayLike, truth: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    p = as_float(pred, "pred", ndim=2)
    t = as_float(truth, "truth", ndim=2)
    same_length(p, t, "pred", "truth")
    return p, t


def within_state_spearman(pred: ArrayLike, truth: ArrayLike) -> float:
    r"""Mean over states of the Spearman correlation between predicted and true candidate values.

    ``pred`` and ``truth`` are ``[M, N]``: row m holds the N candidates of state m.

    .. math:: \bar\rho = \frac{1}{|S|} \sum_{m \in S} \rho(\hat y_m, y_m)

    where :math:`S` excludes states whose truth is constant (nothing to rank; e.g. every
    candidate always fails). A state with constant ``pred`` but varying truth counts as
    :math:`\rho = 0` (the critic expresses no preference), so a collapsed critic is not flattered
    by skipping. ``nan`` if every state is skipped (including N = 1).
    """
    rhos = _state_spearmans(*_as_grid(pred, truth))
    rhos = rhos[~np.isnan(rhos)]
    if not len(rhos):
        return math.nan
    return float(np.mean(rhos))


def _state_spearmans(p: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``[M]``: each state's Spearman of ``pred`` against ``truth``; ``nan`` where the truth is
    constant (skipped), 0 where only ``pred`` is (no preference)."""
    return np.array(
        [
            math.nan if is_constant(tm) else (0.0 if is_constant(pm) else float(stats.spearmanr(pm, tm).statistic))
            for pm, tm in zip(p, t)
        ]
    )


def _random_regret(t: np.ndarray) -> np.ndarray:
    """``[M]``: a uniform random pick's expected regret per state (exactly 0 where the truth is constant)."""
    constant = np.all(t == t[:, :1], axis=1)  # exact 0, not a rounding residue of the mean
    return np.where(constant, 0.0, t.max(axis=1) - t.mean(axis=1))


def _picked(p: np.ndarray, t: np.ndarray) -> np.ndarray:
    """True value of the critic's pick per state; ties in ``pred`` go to the lowest index."""
    return t[np.arange(t.shape[0]), np.argmax(p, axis=1)]


def top1_agreement(pred: ArrayLike, truth: ArrayLike) -> float:
    r"""Fraction of states where the critic's pick is a best candidate by the truth.

    .. math:: \frac1M \sum_m \left[ y_{m, \arg\max_n \hat y_{mn}} = \max_n y_{mn} \right]

    Ties in the truth count as agreement (any tied best is a correct pick); ties in ``pred``
    resolve to the lowest index, as :func:`numpy.argmax` and the reranker do.
    """
    p, t = _as_grid(pred, truth)
    return float(np.mean(_picked(p, t) == t.max(axis=1)))


def regret_ratio(pred: ArrayLike, truth: ArrayLike) -> float:
    r"""Regret of the critic's pick, normalised by the expected regret of a uniform random pick.

    .. math::
        \frac{\frac1M \sum_m \left(\max_n y_{mn} - y_{m, \arg\max_n \hat y_{mn}}\right)}
             {\frac1M \sum_m \left(\max_n y_{mn} - \frac1N \sum_n y_{mn}\right)}

    0 is a perfect pick, 1 is no better than random, above 1 is worse than random. ``nan`` when
    the denominator is 0 (every state's truth is constant, so no pick can matter). Ties in
    ``pred`` resolve to the lowest index.
    """
    p, t = _as_grid(pred, truth)
    random_regret = float(np.mean(_random_regret(t)))
    if random_regret == 0.0:
        return math.nan
    return float(np.mean(t.max(axis=1) - _picked(p, t))) / random_regret


def bootstrap_interval(
    values: ArrayLike, statistic, samples: int = 2000, confidence: float = 0.95, seed: int = 0
) -> tuple[float, float]:
    """Percentile bootstrap interval of ``statistic(rows)`` over rows of ``values`` resampled with
    replacement (rows are states, so the interval is over which states were drawn).

    ``values`` is an array whose first axis is resampled (or a tuple of such arrays, resampled
    together); replicates where the statistic is ``nan`` are dropped. ``(nan, nan)`` when there
    are no rows.
    """
    arrays = values if isinstance(values, tuple) else (values,)
    arrays = tuple(np.asarray(a) for a in arrays)
    m = len(arrays[0])
    if m == 0:
        return math.nan, math.nan
    rng = np.random.default_rng(seed)
    reps = []
    for _ in range(samples):
        idx = rng.integers(0, m, m)
        v = statistic(*(a[idx] for a in arrays))
        if not math.isnan(v):
            reps.append(v)
    if not reps:
        return math.nan, math.nan
    lo, hi = np.quantile(reps, [0.5 - confidence / 2, 0.5 + confidence / 2])
    return float(lo), float(hi)


def ranking_intervals(
    pred: ArrayLike, truth: ArrayLike, samples: int = 2000, confidence: float = 0.95, seed: int = 0
) -> dict[str, tuple[float, float]]:
    """The percentile bootstrap intervals of :func:`within_state_spearman`, :func:`top1_agreement`
    and :func:`regret_ratio` over states: the resamples :func:`bootstrap_interval` draws with the
    same seed, computed from per-state terms (each state's Spearman, hit, regret and a random
    pick's regret are computed once; a resample averages them) instead of re-ranking every
    resampled state, which took a minute for 30 states. Keys are the three function names."""
    p, t = _as_grid(pred, truth)
    m = p.shape[0]
    rho = _state_spearmans(p, t)
    best, picked = t.max(axis=1), _picked(p, t)
    hit = (picked == best).astype(float)
    regret, random_regret = best - picked, _random_regret(t)
    idx = np.random.default_rng(seed).integers(0, m, (samples, m))  # the same draws as bootstrap_interval's loop
    with np.errstate(invalid="ignore", divide="ignore"):
        rho_s = rho[idx]
        counted = (~np.isnan(rho_s)).sum(1)
        reps = {
            "within_state_spearman": np.where(counted > 0, np.nansum(rho_s, 1) / np.maximum(counted, 1), math.nan),
            "top1_agreement": hit[idx].mean(1),
        }
        den = random_regret[idx].mean(1)
        reps["regret_ratio"] = np.where(den == 0.0, math.nan, regret[idx].mean(1) / np.where(den == 0.0, 1.0, den))
    out = {}
    for key, r in reps.items():
        r = r[~np.isnan(r)]
        out[key] = (
            (math.nan, math.nan)
            if not len(r)
            else tuple(float(x) for x in np.quantile(r, [0.5 - confidence / 2, 0.5 + confidence / 2]))
        )
    return out
