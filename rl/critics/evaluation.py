"""The held-out figures a critic's training loop reports, from the one set of measures in :mod:`rl.metrics`."""

from __future__ import annotations

import math

import numpy as np
import torch

from rl import metrics


def value_report(pred: torch.Tensor, returns: torch.Tensor, success: torch.Tensor | None = None) -> dict[str, float]:
    """``{"mse", "r2", "spearman", "spearman_ceiling", "auroc"}`` of predicted vs observed returns
    (and success); ``spearman_ceiling`` is what a perfect prediction would reach
    (:func:`rl.metrics.spearman_ceiling`). All ``nan`` for no rows or a non-finite prediction (a
    diverged critic is reported, not a crash)."""
    p = metrics.to_numpy(pred).astype(np.float64).reshape(-1)
    y = metrics.to_numpy(returns).astype(np.float64).reshape(-1)
    names = ("mse", "r2", "spearman", "spearman_ceiling", "auroc")
    if p.size == 0 or not np.isfinite(p).all():
        return dict.fromkeys(names, math.nan)
    out = {
        "mse": metrics.mse(p, y),
        "r2": metrics.r2(p, y),
        "spearman": metrics.spearman(p, y),
        "spearman_ceiling": metrics.spearman_ceiling(y),
        "auroc": math.nan,
    }
    if success is not None:
        out["auroc"] = metrics.auroc(p, metrics.to_numpy(success).reshape(-1).astype(bool))
    return out
