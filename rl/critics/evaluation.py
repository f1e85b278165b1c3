"""Offline measures of a value estimate, computed with scipy.

``rl`` must not import ``rerank``, so the few measures the critic's training loop reports live
here: R^2 and Spearman (with its tie ceiling) between predicted and observed return-to-go, and the AUROC of the predicted
value as a detector of the row's episode success. Each returns ``nan`` where it is undefined
(constant inputs, a single class) rather than raising.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from scipy import stats


def _np(x: torch.Tensor | np.ndarray) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().double().numpy()
    return np.asarray(x, dtype=np.float64).reshape(-1)


def r2_score(pred: torch.Tensor | np.ndarray, target: torch.Tensor | np.ndarray) -> float:
    """``1 - sum (y - yhat)^2 / sum (y - mean y)^2``; ``nan`` for a constant target."""
    p, y = _np(pred), _np(target)
    if p.shape != y.shape:
        raise ValueError(f"r2_score: pred has {p.size} values, target {y.size}")
    ss_tot = float(((y - y.mean()) ** 2).sum())
    if y.size < 2 or ss_tot == 0.0:
        return math.nan
    return 1.0 - float(((y - p) ** 2).sum()) / ss_tot


def spearman(pred: torch.Tensor | np.ndarray, target: torch.Tensor | np.ndarray) -> float:
    """Spearman rank correlation; ``nan`` when either side is constant."""
    p, y = _np(pred), _np(target)
    if p.shape != y.shape:
        raise ValueError(f"spearman: pred has {p.size} values, target {y.size}")
    if p.size < 2 or np.ptp(p) == 0 or np.ptp(y) == 0:
        return math.nan
    return float(stats.spearmanr(p, y).statistic)


def spearman_ceiling(target: torch.Tensor | np.ndarray) -> float:
    """The highest Spearman any prediction can reach against ``target``, given its ties.

    Ties in the target get average ranks, while a prediction that orders the rows perfectly still
    gives every row its own rank, so the best reachable value is
    ``rho* = corr(ordinal ranks, average ranks)`` (any tie-breaking gives the same value). With a
    fraction ``f`` of tied rows at one value (sparse-reward failures, all return 0) it is about
    ``sqrt(1 - f^3)``: 0.67 at ``f = 0.82``. ``nan`` for a constant target.
    """
    y = _np(target)
    if y.size < 2 or np.ptp(y) == 0:
        return math.nan
    return float(stats.spearmanr(stats.rankdata(y, method="ordinal"), y).statistic)


def auroc(score: torch.Tensor | np.ndarray, label: torch.Tensor | np.ndarray) -> float:
    """Area under the ROC curve of ``score`` for the boolean ``label``, via the Mann-Whitney U.

    ``AUROC = (sum of the positives' ranks - P (P + 1) / 2) / (P N)``, ties get average ranks;
    ``nan`` when only one class is present.
    """
    s, lab = _np(score), _np(label) > 0.5
    if s.shape != lab.shape:
        raise ValueError(f"auroc: score has {s.size} values, label {lab.size}")
    n_pos = int(lab.sum())
    n_neg = lab.size - n_pos
    if n_pos == 0 or n_neg == 0:
        return math.nan
    ranks = stats.rankdata(s)
    return float((ranks[lab].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def value_report(
    pred: torch.Tensor, returns: torch.Tensor, success: torch.Tensor | None = None
) -> dict[str, float]:
    """``{"mse", "r2", "spearman", "spearman_ceiling", "auroc"}`` of predicted vs observed returns
    (and success); ``spearman_ceiling`` is what a perfect prediction would reach (see
    :func:`spearman_ceiling`)."""
    p, y = _np(pred), _np(returns)
    return {
        "mse": float(((p - y) ** 2).mean()) if p.size else math.nan,
        "r2": r2_score(p, y),
        "spearman": spearman(p, y),
        "spearman_ceiling": spearman_ceiling(y),
        "auroc": auroc(p, success) if success is not None else math.nan,
    }
