"""The evaluation's offline mode: every critic's prediction for each executed chunk of the base
arm's episodes against the observed return-to-go (MSE, R², Spearman, Kendall, AUROC, calibration,
SoftOPC)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict

from rl import keys
from rl.data import store
from rerank import metrics as M
from rerank.config import EvaluateConfig


def _predict_executed(critic, decisions: TensorDict) -> np.ndarray:
    preds = []
    for start in range(0, decisions.shape[0], 4096):
        d = decisions[start : start + 4096]
        mean, _ = critic.score(d, d[keys.CHUNK][:, None])
        preds.append(mean[:, 0])
    return torch.cat(preds).numpy()


def offline(cfg: EvaluateConfig, out: Path, critics: dict) -> dict:
    dec_dir = out / "base_decisions"
    shards = store.committed_shards(dec_dir)
    if not shards:
        return {}
    decisions = store.cat_tables([store.load_table(s, "decisions") for s in shards])
    decisions = decisions[
        torch.argsort(decisions[keys.EPISODE] * 10_000 + decisions[keys.DECISION_T])
    ]  # arrival order -> canonical
    observed = decisions[keys.RETURN_TO_GO].numpy().astype(float)
    success = decisions[keys.SUCCESS].numpy().astype(bool)
    result = {}
    for name, critic in critics.items():
        pred = _predict_executed(critic, decisions)
        cal = M.return_calibration(pred, observed, n_bins=10)
        first = decisions[keys.DECISION_T].numpy() == 0
        row = {
            "mse": M.mse(pred, observed),
            "r2": M.r2(pred, observed),
            "spearman": M.spearman(pred, observed),
            "spearman_ceiling": M.spearman_ceiling(observed),
            "kendall": M.kendall(pred, observed),
            "auroc": M.auroc(pred, success),
            "auroc_initial_state": M.auroc(pred[first], success[first]) if first.any() else float("nan"),
            "ece": cal["error"],
            "ece_kind": "binned return calibration (mean |predicted - observed| over 10 bins)",
            "soft_opc": M.soft_opc(pred, success),
            "n_decisions": int(len(pred)),
            "n_episodes": int(len(np.unique(decisions[keys.EPISODE].numpy()))),
        }
        rng = np.random.default_rng(0)
        pick = rng.choice(len(pred), size=min(len(pred), 2000), replace=False)
        row["scatter"] = {"pred": pred[pick].tolist(), "observed": observed[pick].tolist()}
        row["calibration"] = {k: cal[k] for k in ("centres", "predicted", "observed", "counts")}
        result[name] = row
    return result
