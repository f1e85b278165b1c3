"""Evaluation statistics: online success rates, paired comparisons, branched ranking metrics.

The regression, ranking and calibration measures of value predictions live in :mod:`rl.metrics`
(one implementation, shared with the critics' training loop) and are re-exported here, so
``rerank.metrics`` is the one namespace an evaluation needs. The branched metrics take 2-D
``[M, N]`` arrays (M saved states, N candidate chunks each); the conventions on inputs are those
of :mod:`rl.metrics`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy import stats

from rl.metrics import (  # noqa: F401  (re-exported: the offline measures)
    ArrayLike,
    CalibrationCurve,
    as_bool,
    as_float,
    auroc,
    calibration_curve,
    ece,
    is_constant,
    kendall,
    mse,
    r2,
    return_calibration,
    same_length,
    soft_opc,
    spearman,
    spearman_ceiling,
)

__all__ = [
    "CalibrationCurve", "auroc", "bootstrap_interval", "calibration_curve", "ece", "headroom_captured", "kendall",
    "mcnemar", "mean_interval", "mse", "paired_difference", "pass_at_n", "r2", "regret_ratio", "return_calibration",
    "soft_opc", "spearman", "spearman_ceiling", "top1_agreement", "wilson_interval", "within_state_spearman",
]

# McNemar: below this many discordant pairs the exact binomial test is used, otherwise chi-square.
MCNEMAR_EXACT_BELOW = 25


# --------------------------------------------------------------------------------------------
# online evaluation: success rates and paired comparisons
# --------------------------------------------------------------------------------------------


def _as_count(x: Any, name: str) -> int:
    if isinstance(x, bool) or not isinstance(x, (int, np.integer, float, np.floating)):
        raise ValueError(f"{name} must be a non-negative integer count, got {x!r}")
    if not float(x).is_integer() or x < 0:
        raise ValueError(f"{name} must be a non-negative integer count, got {x!r}")
    return int(x)


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    r"""Wilson score interval for a binomial proportion.

    With :math:`\hat p = k/n` and :math:`z` the two-sided normal quantile
    (:math:`z = \Phi^{-1}(1 - \alpha/2)`, 1.96 for 95 %):

    .. math::
        \frac{\hat p + \frac{z^2}{2n}}{1 + \frac{z^2}{n}} \pm
        \frac{z}{1 + \frac{z^2}{n}} \sqrt{\frac{\hat p (1 - \hat p)}{n} + \frac{z^2}{4n^2}}

    The bounds are exactly 0 when k = 0 and exactly 1 when k = n. With n = 0 there is no
    information and the whole range ``(0.0, 1.0)`` is returned.
    """
    k = _as_count(successes, "successes")
    n_ = _as_count(n, "n")
    if k > n_:
        raise ValueError(f"successes ({k}) must not exceed n ({n_})")
    if not (0.0 < confidence < 1.0):
        raise ValueError(f"confidence must be in (0, 1), got {confidence!r}")
    if n_ == 0:
        return (0.0, 1.0)
    z = float(stats.norm.ppf(0.5 + confidence / 2.0))
    p = k / n_
    denom = 1.0 + z * z / n_
    centre = (p + z * z / (2.0 * n_)) / denom
    half = z / denom * math.sqrt(p * (1.0 - p) / n_ + z * z / (4.0 * n_ * n_))
    low = 0.0 if k == 0 else max(0.0, centre - half)
    high = 1.0 if k == n_ else min(1.0, centre + half)
    return (low, high)


def mcnemar(a_success: ArrayLike, b_success: ArrayLike) -> dict[str, Any]:
    r"""McNemar's test for paired binary outcomes (arm A vs arm B from the same starts).

    Discordant counts: ``b01`` = A failed and B succeeded, ``b10`` = A succeeded and B failed;
    :math:`d = b_{01} + b_{10}`. Under H0 (equal success rates) :math:`b_{01} \sim
    \mathrm{Bin}(d, 1/2)`.

    - :math:`d = 0`: no evidence either way, ``statistic = 0.0``, ``p_value = 1.0``
      (``method = "none"``).
    - :math:`d < 25`: exact two-sided binomial test (``scipy.stats.binomtest``);
      ``statistic = min(b01, b10)`` (``method = "exact"``).
    - otherwise: chi-square with one degree of freedom and continuity correction,
      :math:`\chi^2 = \max(0, |b_{01} - b_{10}| - 1)^2 / d` (``method = "chi2"``).

    Returns ``{"b01": int, "b10": int, "statistic": float, "p_value": float, "method": str}``.
    """
    a = as_bool(a_success, "a_success")
    b = as_bool(b_success, "b_success")
    same_length(a, b, "a_success", "b_success")
    b01 = int(np.sum(~a & b))
    b10 = int(np.sum(a & ~b))
    d = b01 + b10
    if d == 0:
        statistic, p_value, method = 0.0, 1.0, "none"
    elif d < MCNEMAR_EXACT_BELOW:
        statistic = float(min(b01, b10))
        p_value = float(stats.binomtest(b01, d, 0.5, alternative="two-sided").pvalue)
        method = "exact"
    else:
        statistic = max(0.0, abs(b01 - b10) - 1.0) ** 2 / d
        p_value = float(stats.chi2.sf(statistic, df=1))
        method = "chi2"
    return {
        "b01": b01,
        "b10": b10,
        "statistic": float(statistic),
        "p_value": min(1.0, p_value),
        "method": method,
    }


def headroom_captured(reranked: float, base: float, oracle: float) -> float:
    r"""Fraction of the base-to-oracle gap the reranker closes, at one N.

    .. math:: H = \frac{\mathrm{reranked} - \mathrm{base}}{\mathrm{oracle} - \mathrm{base}}

    1 means the reranker matches best-of-N, 0 means no gain over the base policy; it can be
    negative or exceed 1 with sampling noise and is not clipped. ``nan`` when oracle == base;
    ``ValueError`` if any input is not a finite number.
    """
    vals = []
    for name, v in (("reranked", reranked), ("base", base), ("oracle", oracle)):
        try:
            fv = float(v)
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be a number (a success rate), got {v!r}") from None
        if not math.isfinite(fv):
            raise ValueError(f"{name} must be a finite number, got {v!r}")
        vals.append(fv)
    r, b, o = vals
    if o == b:
        return math.nan
    return (r - b) / (o - b)


# --------------------------------------------------------------------------------------------
# branched rollouts: M saved states x N candidates, truth = mean return over R rollouts
# --------------------------------------------------------------------------------------------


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
    p, t = _as_grid(pred, truth)
    rhos = []
    for pm, tm in zip(p, t):
        if is_constant(tm):
            continue
        rhos.append(0.0 if is_constant(pm) else float(stats.spearmanr(pm, tm).statistic))
    if not rhos:
        return math.nan
    return float(np.mean(rhos))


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
    best = t.max(axis=1)
    constant = np.all(t == t[:, :1], axis=1)  # exact 0, not a rounding residue of the mean
    random_regret = float(np.mean(np.where(constant, 0.0, best - t.mean(axis=1))))
    if random_regret == 0.0:
        return math.nan
    return float(np.mean(best - _picked(p, t))) / random_regret



def paired_difference(a: ArrayLike, b: ArrayLike, confidence: float = 0.95) -> dict[str, float]:
    r"""Mean of the paired differences ``d_e = a_e - b_e`` with a Student-t interval and p-value.

    .. math:: \bar d \pm t_{1-\alpha/2,\,n-1} \frac{s_d}{\sqrt n}, \qquad
              t = \frac{\bar d}{s_d / \sqrt n}

    The paired t-test of :math:`H_0: E[d] = 0`. With one episode, or all differences equal,
    the interval collapses to the mean (``p`` is 1 when the mean is 0, else 0).
    Returns ``{"mean", "ci_low", "ci_high", "p_value", "n"}``.
    """
    x, y = as_float(a, "a"), as_float(b, "b")
    same_length(x, y, "a", "b")
    d = x - y
    n = len(d)
    mean = float(d.mean())
    sd = float(d.std(ddof=1)) if n > 1 else 0.0
    if sd == 0.0:
        return {"mean": mean, "ci_low": mean, "ci_high": mean, "p_value": 1.0 if mean == 0.0 else 0.0, "n": n}
    se = sd / math.sqrt(n)
    half = float(stats.t.ppf(0.5 + confidence / 2, n - 1)) * se
    p = float(2 * stats.t.sf(abs(mean / se), n - 1))
    return {"mean": mean, "ci_low": mean - half, "ci_high": mean + half, "p_value": p, "n": n}


def mean_interval(x: ArrayLike, confidence: float = 0.95) -> tuple[float, float]:
    """Student-t interval of a mean (a point interval for one value or constant values)."""
    v = as_float(x, "x")
    out = paired_difference(v, np.zeros_like(v), confidence)
    return out["ci_low"], out["ci_high"]


def bootstrap_interval(values: ArrayLike, statistic, samples: int = 2000, confidence: float = 0.95,
                       seed: int = 0) -> tuple[float, float]:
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


def pass_at_n(successes: int, samples: int, n: int) -> float:
    """Unbiased pass@n from ``samples`` independent tries of which ``successes`` succeeded.

    The probability that at least one of ``n`` tries drawn without replacement from the
    ``samples`` succeeds: ``1 − C(samples − successes, n) / C(samples, n)`` (Chen et al. 2021).
    Needs ``n <= samples``.
    """
    c, m = _as_count(successes, "successes"), _as_count(samples, "samples")
    n = _as_count(n, "n")
    if c > m or n < 1 or n > m:
        raise ValueError(f"pass@n needs 0 <= successes <= samples and 1 <= n <= samples; got c={c}, m={m}, n={n}")
    if m - c < n:
        return 1.0
    # product form of C(m-c, n) / C(m, n), stable for large m
    ratio = 1.0
    for i in range(n):
        ratio *= (m - c - i) / (m - i)
    return 1.0 - ratio
