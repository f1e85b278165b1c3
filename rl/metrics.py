"""Statistics of value predictions: regression, ranking and classification quality.

One implementation, used by the critics' training loop (:mod:`rl.critics.evaluation`) and by the
evaluation (:mod:`rerank.metrics`, which adds the online and branched statistics).

Every function is pure and takes 1-D arrays (numpy arrays, sequences, or torch tensors, which are
detached and copied to the CPU). Inputs are validated and a ``ValueError`` names the argument,
what was wrong and what is expected:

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
    "as_bool",
    "as_float",
    "auroc",
    "calibration_curve",
    "ece",
    "is_constant",
    "kendall",
    "mse",
    "r2",
    "return_calibration",
    "same_length",
    "soft_opc",
    "spearman",
    "spearman_ceiling",
    "to_numpy",
]


# --------------------------------------------------------------------------------------------
# input conversion and validation
# --------------------------------------------------------------------------------------------


def to_numpy(x: ArrayLike) -> np.ndarray:
    """Convert ``x`` to a numpy array; torch tensors are detached and moved to the CPU."""
    if type(x).__module__.startswith("torch") and hasattr(x, "detach"):
        t = x.detach().cpu()
        if t.dtype.is_floating_point:  # covers float16 / bfloat16, which numpy cannot take as is
            t = t.double()
        return t.numpy()
    return np.asarray(x)


def as_float(x: ArrayLike, name: str, ndim: int = 1) -> np.ndarray:
    """``x`` as a finite, non-empty float64 array with ``ndim`` dimensions."""
    a = to_numpy(x)
    if a.ndim != ndim:
        raise ValueError(
            f"{name} must be a {ndim}-D array, got shape {a.shape}" + ("; squeeze or flatten it first" if ndim == 1 else "")
        )
    if a.size == 0:
        raise ValueError(f"{name} is empty; expected at least one element")
    if a.dtype.kind not in "biuf":
        raise ValueError(f"{name} must be real-valued (bool, int or float), got dtype {a.dtype}")
    a = a.astype(np.float64)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains nan or inf; expected finite values")
    return a


def as_bool(x: ArrayLike, name: str) -> np.ndarray:
    """``x`` as a non-empty 1-D bool array; accepts bool, or numbers that are all 0 or 1."""
    a = to_numpy(x)
    if a.ndim != 1:
        raise ValueError(f"{name} must be a 1-D array, got shape {a.shape}; squeeze it first")
    if a.size == 0:
        raise ValueError(f"{name} is empty; expected at least one element")
    if a.dtype == np.bool_:
        return a
    if a.dtype.kind not in "iuf" or not np.all((a == 0) | (a == 1)):
        bad = a[~((a == 0) | (a == 1))][:5] if a.dtype.kind in "iuf" else a[:5]
        raise ValueError(f"{name} must be boolean (True/False or 0/1), got dtype {a.dtype} with values such as {bad.tolist()}")
    return a.astype(bool)


def same_length(a: np.ndarray, b: np.ndarray, name_a: str, name_b: str) -> None:
    if a.shape != b.shape:
        raise ValueError(f"{name_a} and {name_b} must have the same shape, got {a.shape} and {b.shape}")


def is_constant(a: np.ndarray) -> bool:
    return bool(np.all(a == a.flat[0]))


# --------------------------------------------------------------------------------------------
# regression and ranking quality (offline, held-out decisions)
# --------------------------------------------------------------------------------------------


def mse(pred: ArrayLike, target: ArrayLike) -> float:
    r"""Mean squared error.

    .. math:: \mathrm{MSE} = \frac{1}{n} \sum_i (\hat y_i - y_i)^2
    """
    p = as_float(pred, "pred")
    t = as_float(target, "target")
    same_length(p, t, "pred", "target")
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
    p = as_float(pred, "pred")
    t = as_float(target, "target")
    same_length(p, t, "pred", "target")
    ss_tot = float(np.sum((t - t.mean()) ** 2))
    if ss_tot == 0.0:
        return math.nan
    ss_res = float(np.sum((t - p) ** 2))
    return 1.0 - ss_res / ss_tot


def spearman_ceiling(target: ArrayLike) -> float:
    """The highest Spearman any prediction can reach against ``target``, given its ties.

    Ties in the target get average ranks, while a prediction that orders the rows perfectly still
    gives every row its own rank, so the best reachable value is
    ``rho* = corr(ordinal ranks, average ranks)`` (any tie-breaking gives the same value). With a
    fraction ``f`` of tied rows at one value (sparse-reward failures, all return 0) it is about
    ``sqrt(1 - f^3)``: 0.67 at ``f = 0.82``. ``nan`` for a constant target.
    """
    y = as_float(target, "target")
    if is_constant(y):
        return math.nan
    return float(stats.spearmanr(stats.rankdata(y, method="ordinal"), y).statistic)


def spearman(pred: ArrayLike, target: ArrayLike) -> float:
    r"""Spearman rank correlation: Pearson correlation of the average ranks.

    .. math:: \rho = \mathrm{corr}(\mathrm{rank}(\hat y), \mathrm{rank}(y))

    Ties receive the average of the ranks they span. If either input is constant (which includes
    n = 1) the correlation is undefined and ``nan`` is returned without a warning.
    """
    p = as_float(pred, "pred")
    t = as_float(target, "target")
    same_length(p, t, "pred", "target")
    if is_constant(p) or is_constant(t):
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
    p = as_float(pred, "pred")
    t = as_float(target, "target")
    same_length(p, t, "pred", "target")
    if is_constant(p) or is_constant(t):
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
    s = as_float(score, "score")
    y = as_bool(label, "label")
    same_length(s, y, "score", "label")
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
    p = as_float(prob, "prob")
    y = as_bool(label, "label")
    same_length(p, y, "prob", "label")
    if np.any((p < 0.0) | (p > 1.0)):
        raise ValueError(
            f"prob must lie in [0, 1], got values in [{p.min():.4g}, {p.max():.4g}]; pass probabilities, not logits or returns"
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
    p = as_float(pred, "pred")
    s = as_bool(success, "success")
    same_length(p, s, "pred", "success")
    if not s.any():
        return math.nan
    return float(p[s].mean() - p.mean())


def return_calibration(pred: ArrayLike, observed: ArrayLike, n_bins: int = 10) -> dict[str, Any]:
    """Calibration of predicted returns: equal-width bins over the prediction range; per bin the
    mean prediction and mean observed return; the error is ``sum_b (n_b / N) |mean_pred_b − mean_obs_b|``.

    Returns ``{"error", "centres", "predicted", "observed", "counts"}`` (empty bins have nan means).
    """
    p = as_float(pred, "pred")
    o = as_float(observed, "observed")
    same_length(p, o, "pred", "observed")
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
    return {
        "error": err,
        "centres": ((edges[:-1] + edges[1:]) / 2).tolist(),
        "predicted": mp.tolist(),
        "observed": mo.tolist(),
        "counts": counts.tolist(),
    }
