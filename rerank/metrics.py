"""Evaluation statistics: offline critic quality, online success rates and paired tests.

Every function is pure and takes 1-D arrays (numpy arrays, sequences, or torch tensors, which are
detached and copied to the CPU) unless it says otherwise; the branched-rollout metrics take 2-D
``[M, N]`` arrays (M saved states, N candidate chunks each). Inputs are validated and a
``ValueError`` names the argument, what was wrong and what is expected.

Conventions shared by all functions:

- Empty inputs raise ``ValueError``; non-finite values (nan, inf) in real-valued inputs raise
  ``ValueError``.
- Boolean inputs (labels, successes) must be ``bool`` or take only the values 0 and 1.
- Where a statistic is undefined (constant input to a correlation, a single class for AUROC, a
  zero denominator) the function returns ``nan`` (a float), never raises and never warns.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, NamedTuple, Union

import numpy as np
import numpy.typing as npt
from scipy import stats

if TYPE_CHECKING:  # torch is optional for this module: imported only for the annotation
    import torch

    ArrayLike = Union[npt.ArrayLike, torch.Tensor]
else:
    ArrayLike = Any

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
    "soft_opc",
    "spearman",
    "spearman_ceiling",
    "top1_agreement",
    "wilson_interval",
    "within_state_spearman",
]

# McNemar: below this many discordant pairs the exact binomial test is used, otherwise chi-square.
MCNEMAR_EXACT_BELOW = 25


# --------------------------------------------------------------------------------------------
# input conversion and validation
# --------------------------------------------------------------------------------------------


def _to_numpy(x: ArrayLike) -> np.ndarray:
    """Convert ``x`` to a numpy array; torch tensors are detached and moved to the CPU."""
    if type(x).__module__.startswith("torch") and hasattr(x, "detach"):
        t = x.detach().cpu()
        if t.dtype.is_floating_point:  # covers float16 / bfloat16, which numpy cannot take as is
            t = t.double()
        return t.numpy()
    return np.asarray(x)


def _as_float(x: ArrayLike, name: str, ndim: int = 1) -> np.ndarray:
    """``x`` as a finite, non-empty float64 array with ``ndim`` dimensions."""
    a = _to_numpy(x)
    if a.ndim != ndim:
        raise ValueError(
            f"{name} must be a {ndim}-D array, got shape {a.shape}"
            + ("; squeeze or flatten it first" if ndim == 1 else "")
        )
    if a.size == 0:
        raise ValueError(f"{name} is empty; expected at least one element")
    if a.dtype.kind not in "biuf":
        raise ValueError(f"{name} must be real-valued (bool, int or float), got dtype {a.dtype}")
    a = a.astype(np.float64)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains nan or inf; expected finite values")
    return a


def _as_bool(x: ArrayLike, name: str) -> np.ndarray:
    """``x`` as a non-empty 1-D bool array; accepts bool, or numbers that are all 0 or 1."""
    a = _to_numpy(x)
    if a.ndim != 1:
        raise ValueError(f"{name} must be a 1-D array, got shape {a.shape}; squeeze it first")
    if a.size == 0:
        raise ValueError(f"{name} is empty; expected at least one element")
    if a.dtype == np.bool_:
        return a
    if a.dtype.kind not in "iuf" or not np.all((a == 0) | (a == 1)):
        bad = a[~((a == 0) | (a == 1))][:5] if a.dtype.kind in "iuf" else a[:5]
        raise ValueError(
            f"{name} must be boolean (True/False or 0/1), got dtype {a.dtype} with values such as "
            f"{bad.tolist()}"
        )
    return a.astype(bool)


def _same_length(a: np.ndarray, b: np.ndarray, name_a: str, name_b: str) -> None:
    if a.shape != b.shape:
        raise ValueError(
            f"{name_a} and {name_b} must have the same shape, got {a.shape} and {b.shape}"
        )


def _is_constant(a: np.ndarray) -> bool:
    return bool(np.all(a == a.flat[0]))


# --------------------------------------------------------------------------------------------
# regression and ranking quality (offline, held-out decisions)
# --------------------------------------------------------------------------------------------


def mse(pred: ArrayLike, target: ArrayLike) -> float:
    r"""Mean squared error.

    .. math:: \mathrm{MSE} = \frac{1}{n} \sum_i (\hat y_i - y_i)^2
    """
    p = _as_float(pred, "pred")
    t = _as_float(target, "target")
    _same_length(p, t, "pred", "target")
    return float(np.mean((p - t) ** 2))


def r2(pred: ArrayLike, target: ArrayLike) -> float:
    r"""Coefficient of determination.

    .. math::
        R^2 = 1 - \frac{SS_\mathrm{res}}{SS_\mathrm{tot}}, \quad
        SS_\mathrm{res} = \sum_i (y_i - \hat y_i)^2, \quad
        SS_\mathrm{tot} = \sum_i (y_i - \bar y)^2

    It is 1 for a perfect prediction, 0 for predicting the mean of the target, and negative for
    anything worse. When the target is constant (:math:`SS_\mathrm{tot} = 0`, including n = 1)
    it is undefined and ``nan`` is returned, even if the prediction is exact.
    """
    p = _as_float(pred, "pred")
    t = _as_float(target, "target")
    _same_length(p, t, "pred", "target")
    ss_tot = float(np.sum((t - t.mean()) ** 2))
    if ss_tot == 0.0:
        return math.nan
    ss_res = float(np.sum((t - p) ** 2))
    return 1.0 - ss_res / ss_tot


def spearman_ceiling(target: ArrayLike) -> float:
    """The Spearman a perfect ordering of the rows reaches against ``target``, given its ties.

    Same definition as :func:`rl.critics.evaluation.spearman_ceiling` (delegates to it):
    ``corr(ordinal ranks, average ranks)``; about ``sqrt(1 - f^3)`` for a tied fraction ``f``.
    """
    from rl.critics.evaluation import spearman_ceiling as _ceiling

    return _ceiling(_as_float(target, "target"))


def spearman(pred: ArrayLike, target: ArrayLike) -> float:
    r"""Spearman rank correlation: Pearson correlation of the average ranks.

    .. math:: \rho = \mathrm{corr}(\mathrm{rank}(\hat y), \mathrm{rank}(y))

    Ties receive the average of the ranks they span. If either input is constant (which includes
    n = 1) the correlation is undefined and ``nan`` is returned without a warning.
    """
    p = _as_float(pred, "pred")
    t = _as_float(target, "target")
    _same_length(p, t, "pred", "target")
    if _is_constant(p) or _is_constant(t):
        return math.nan
    return float(stats.spearmanr(p, t).statistic)


def kendall(pred: ArrayLike, target: ArrayLike) -> float:
    r"""Kendall's tau-b rank correlation.

    .. math::
        \tau_b = \frac{n_c - n_d}{\sqrt{(n_0 - n_1)(n_0 - n_2)}}, \quad n_0 = n(n-1)/2

    with :math:`n_c` / :math:`n_d` the concordant / discordant pairs and :math:`n_1`,
    :math:`n_2` the pairs tied in ``pred`` and in ``target`` (pairs tied in either count in
    neither :math:`n_c` nor :math:`n_d`). If either input is constant (including n = 1) the
    correlation is undefined and ``nan`` is returned without a warning.
    """
    p = _as_float(pred, "pred")
    t = _as_float(target, "target")
    _same_length(p, t, "pred", "target")
    if _is_constant(p) or _is_constant(t):
        return math.nan
    return float(stats.kendalltau(p, t, variant="b").statistic)


# --------------------------------------------------------------------------------------------
# classification and calibration (predicted success probability vs episode outcome)
# --------------------------------------------------------------------------------------------


def auroc(score: ArrayLike, label: ArrayLike) -> float:
    r"""Area under the ROC curve, in the Mann-Whitney form.

    .. math::
        \mathrm{AUROC} = \frac{1}{n_+ n_-} \sum_{i: y_i=1} \sum_{j: y_j=0}
            \left( [s_i > s_j] + \tfrac12 [s_i = s_j] \right)

    i.e. the probability that a random positive scores above a random negative, ties counted
    one half. Computed from average ranks:
    :math:`(R_+ - n_+(n_+ + 1)/2) / (n_+ n_-)` with :math:`R_+` the rank sum of the positives.
    If ``label`` holds a single class the AUROC is undefined and ``nan`` is returned.
    """
    s = _as_float(score, "score")
    y = _as_bool(label, "label")
    _same_length(s, y, "score", "label")
    n_pos = int(y.sum())
    n_neg = y.size - n_pos
    if n_pos == 0 or n_neg == 0:
        return math.nan
    ranks = stats.rankdata(s, method="average")
    u = float(ranks[y].sum()) - n_pos * (n_pos + 1) / 2.0
    return u / (n_pos * n_neg)


class CalibrationCurve(NamedTuple):
    """Per-bin reliability statistics; empty bins have ``nan`` predicted and observed."""

    centres: np.ndarray  # [n_bins] bin centres (i + 0.5) / n_bins
    predicted: np.ndarray  # [n_bins] mean predicted probability in the bin
    observed: np.ndarray  # [n_bins] fraction of positive labels in the bin
    counts: np.ndarray  # [n_bins] int64, number of samples in the bin


def _check_prob(prob: ArrayLike, label: ArrayLike, n_bins: int) -> tuple[np.ndarray, np.ndarray]:
    p = _as_float(prob, "prob")
    y = _as_bool(label, "label")
    _same_length(p, y, "prob", "label")
    if np.any((p < 0.0) | (p > 1.0)):
        raise ValueError(
            f"prob must lie in [0, 1], got values in [{p.min():.4g}, {p.max():.4g}]; "
            "pass probabilities, not logits or returns"
        )
    if isinstance(n_bins, bool) or not isinstance(n_bins, (int, np.integer)) or n_bins < 1:
        raise ValueError(f"n_bins must be a positive integer, got {n_bins!r}")
    return p, y


def _bin_index(p: np.ndarray, n_bins: int) -> np.ndarray:
    """Equal-width bin of each probability: bin b holds [b/B, (b+1)/B), the last also holds 1."""
    return np.minimum((p * n_bins).astype(np.int64), n_bins - 1)


def calibration_curve(prob: ArrayLike, label: ArrayLike, n_bins: int = 10) -> CalibrationCurve:
    r"""Reliability diagram data with ``n_bins`` equal-width bins on [0, 1].

    Bin :math:`b` holds the probabilities in :math:`[b/B, (b+1)/B)` (the last bin also holds
    1.0). For each bin returns its centre :math:`(b + 1/2)/B`, the mean predicted probability
    :math:`\bar p_b`, the observed positive frequency :math:`\bar y_b` and the count
    :math:`n_b`. Empty bins report ``nan`` for the two means and 0 for the count.
    """
    p, y = _check_prob(prob, label, n_bins)
    idx = _bin_index(p, n_bins)
    counts = np.bincount(idx, minlength=n_bins).astype(np.int64)
    sum_p = np.bincount(idx, weights=p, minlength=n_bins)
    sum_y = np.bincount(idx, weights=y.astype(np.float64), minlength=n_bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        predicted = np.where(counts > 0, sum_p / counts, np.nan)
        observed = np.where(counts > 0, sum_y / counts, np.nan)
    centres = (np.arange(n_bins) + 0.5) / n_bins
    return CalibrationCurve(centres, predicted, observed, counts)


def ece(prob: ArrayLike, label: ArrayLike, n_bins: int = 10) -> float:
    r"""Expected calibration error with equal-width bins (see :func:`calibration_curve`).

    .. math:: \mathrm{ECE} = \sum_b \frac{n_b}{n} \left| \bar p_b - \bar y_b \right|

    Empty bins contribute nothing. 0 is perfectly calibrated; the maximum is 1.
    """
    curve = calibration_curve(prob, label, n_bins)
    nz = curve.counts > 0
    weights = curve.counts[nz] / curve.counts.sum()
    return float(np.sum(weights * np.abs(curve.predicted[nz] - curve.observed[nz])))


def soft_opc(pred: ArrayLike, success: ArrayLike) -> float:
    r"""SoftOPC: mean prediction on successful episodes minus the mean on all.

    .. math::
        \mathrm{SoftOPC} = \frac{\sum_i \hat y_i [s_i]}{\sum_i [s_i]} - \frac1n \sum_i \hat y_i

    Positive when the critic values successful episodes above average. With no successful
    episode the first mean is undefined and ``nan`` is returned; with all successful it is 0.
    """
    p = _as_float(pred, "pred")
    s = _as_bool(success, "success")
    _same_length(p, s, "pred", "success")
    if not s.any():
        return math.nan
    return float(p[s].mean() - p.mean())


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
    a = _as_bool(a_success, "a_success")
    b = _as_bool(b_success, "b_success")
    _same_length(a, b, "a_success", "b_success")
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
    p = _as_float(pred, "pred", ndim=2)
    t = _as_float(truth, "truth", ndim=2)
    _same_length(p, t, "pred", "truth")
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
        if _is_constant(tm):
            continue
        rhos.append(0.0 if _is_constant(pm) else float(stats.spearmanr(pm, tm).statistic))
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
    x, y = _as_float(a, "a"), _as_float(b, "b")
    _same_length(x, y, "a", "b")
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
    v = _as_float(x, "x")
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


def return_calibration(pred: ArrayLike, observed: ArrayLike, n_bins: int = 10) -> dict[str, Any]:
    """Calibration of predicted returns: equal-width bins over the prediction range; per bin the
    mean prediction and mean observed return; the error is ``sum_b (n_b / N) |mean_pred_b − mean_obs_b|``.

    Returns ``{"error", "centres", "predicted", "observed", "counts"}`` (empty bins have nan means).
    """
    p = _as_float(pred, "pred")
    o = _as_float(observed, "observed")
    _same_length(p, o, "pred", "observed")
    if n_bins < 1:
        raise ValueError(f"n_bins must be >= 1, got {n_bins}")
    lo, hi = float(p.min()), float(p.max())
    if hi - lo < 1e-12:
        hi = lo + 1e-12
    edges = np.linspace(lo, hi, n_bins + 1)
    idx = np.clip(np.searchsorted(edges, p, side="right") - 1, 0, n_bins - 1)
    counts = np.bincount(idx, minlength=n_bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        mp = np.bincount(idx, weights=p, minlength=n_bins) / counts
        mo = np.bincount(idx, weights=o, minlength=n_bins) / counts
    filled = counts > 0
    err = float(np.sum(counts[filled] / counts.sum() * np.abs(mp[filled] - mo[filled])))
    return {"error": err, "centres": ((edges[:-1] + edges[1:]) / 2).tolist(), "predicted": mp.tolist(),
            "observed": mo.tolist(), "counts": counts.tolist()}
