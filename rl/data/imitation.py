"""Behaviour cloning from a dataset folder, as ``rerank-train-policy`` does: fit a chunk policy to
the dataset's decision rows (all of them, or only the successful episodes' for filtered BC).
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from rl import keys
from rl.data.dataset import EpisodeDataset
from rl.outputs import run_dir


def train_policy_from_config(cfg: dict) -> tuple[Path, dict]:
    from rl.policies.flow import FlowConfig, train_flow

    torch.set_num_threads(int(cfg.get("torch_threads", 2)))
    policy_cfg = dict(cfg["policy"])
    name = policy_cfg.pop("name", "flow")
    if name != "flow":
        raise ValueError(f"rerank-train-policy trains policy=flow; got policy={name!r}")
    policy_cfg.pop("checkpoint", None)
    policy_cfg["seed"] = int(cfg.get("seed", policy_cfg.get("seed", 0)))
    flow_cfg = FlowConfig.from_mapping(policy_cfg)
    ds = EpisodeDataset.open(cfg["dataset"])
    split = ds.split(by="episode", val_fraction=float(cfg.get("val_fraction", 0.1)), seed=int(cfg.get("seed", 0)))
    train, val = split.train, split.val
    if bool(cfg.get("success_only", False)):  # filtered BC: imitate only the episodes that succeeded
        train, val = train[train.get(keys.SUCCESS).reshape(-1)], val[val.get(keys.SUCCESS).reshape(-1)]
        if train.shape[0] == 0:
            raise ValueError(f"success_only=true but {cfg['dataset']} has no successful training episode")
    out = run_dir(cfg)
    policy, metrics = train_flow(flow_cfg, train, val, progress=bool(cfg.get("progress", True)), task=ds.task)
    path = out / "policy.pt"
    policy.save(path, task=ds.task)
    metrics.update(dataset=str(ds.root), dataset_hash=ds.hash, config=cfg)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2, default=str))
    print(f"flow policy: final val loss {metrics['val_loss'][-1] if metrics.get('val_loss') else float('nan'):.4f}")
    print(f"checkpoint: {path}")
    return path, metrics
