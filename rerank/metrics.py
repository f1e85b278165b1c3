"""Evaluation statistics: online success rates, paired comparisons, branched ranking metrics.

The regression, ranking and calibration measures of value predictions live in :mod:`rl.metrics`
(one implementation, shared with the critics' training loop), the branched within-state ranking
measures in :mod:`rl.ranking` (shared with ``rerank-train-critic``'s estimate); both are
re-exported here, so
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
from rl.ranking import bootstrap_interval, regret_ratio, top1_agreement, within_state_spearman  # noqa: F401  (re-exported)

__all__ = [
    "CalibrationCurve",
    "auroc",
    "bootstrap_interval",
    "calibration_curve",
    "ece",
    "headroom_captured",
    "kendall",
    "mcnemar",
    "mean_interval",
    "mse",
    "paired_difference",
    "pass_at_n",
    "r2",
    "regret_ratio",
    "return_calibration",
    "soft_opc",
    "spearman",
    "spearman_ceiling",
    "top1_agreement",
    "wilson_interval",
    "within_state_spearman",
]

# McNemar: below this many discordant pairs the exact binomial test is used, otherwise the
# continuity-corrected chi-square (the usual threshold: there the chi-square approximation holds)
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

    ``method`` names the test used (the evaluation report records it as ``mcnemar_test``):

    - :math:`d = 0`: no evidence either way, ``statistic = 0.0``, ``p_value = 1.0``
      (``method = "none"``).
    - :math:`d < 25` (:data:`MCNEMAR_EXACT_BELOW`): the exact two-sided binomial test on the
      discordant pairs (``scipy.stats.binomtest(b01, d, 1/2)``); ``statistic = min(b01, b10)``
      (``method = "exact"``). With few discordant pairs the chi-square approximation is poor.
    - otherwise: chi-square with one degree of freedom and continuity correction,
      :math:`\chi^2 = \max(0, |b_{01} - b_{10}| - 1)^2 / d` (``method = "chi2_cc"``).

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
        method = "chi2_cc"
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
# paired returns (the branched within-state measures are rl.ranking's, re-exported above)
# --------------------------------------------------------------------------------------------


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
