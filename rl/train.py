"""``rerank-train-critic`` and ``rerank-train-policy``: the Hydra training commands.

Both read a dataset folder, hold out whole episodes (or whole variants), train, and write the
checkpoint and ``metrics.json`` into the run folder, whose path they print.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import torch

from rl import keys
from rl.cli import hydra_command, run_dir
from rl.data.dataset import EpisodeDataset


def _logger(kind: str, out: Path):
    if kind in (None, "none"):
        return None
    from torchrl.record.loggers import get_logger

    return get_logger(kind, logger_name=str(out / "logs"), experiment_name="train")


def choose_split(ds: EpisodeDataset, split_by: str, val_fraction: float, seed: int):
    n_variants = len(set(ds.manifest.get("variant_ids", [])))
    by = split_by
    if by == "auto":
        by = "variant" if n_variants >= 4 else "episode"
    return by, ds.split(by=by, val_fraction=val_fraction, seed=seed)


def train_critic_from_config(cfg: dict) -> tuple[Path, dict]:
    from rl.critics import train_critic

    torch.set_num_threads(int(cfg.get("torch_threads", 2)))
    ds = EpisodeDataset.open(cfg["dataset"])
    by, split = choose_split(ds, cfg.get("split_by", "auto"), float(cfg.get("val_fraction", 0.2)), int(cfg.get("split_seed", 0)))
    critic_cfg = dict(cfg["critic"])
    critic_cfg["seed"] = int(cfg.get("seed", critic_cfg.get("seed", 0)))
    if abs(float(critic_cfg.get("gamma", ds.manifest["gamma"])) - float(ds.manifest["gamma"])) > 1e-12:
        print(f"critic.gamma {critic_cfg.get('gamma')} differs from the dataset's {ds.manifest['gamma']}: using the dataset's")
    critic_cfg["gamma"] = float(ds.manifest["gamma"])
    out = run_dir(cfg)
    state_names = [f"{name}[{i}]" for name, size in ds.manifest.get("state_layout", []) for i in range(size)] or None
    t0 = time.time()
    critic, metrics = train_critic(critic_cfg, split.train, split.val, progress=bool(cfg.get("progress", True)),
                                   logger=_logger(cfg.get("logger", "csv"), out), task=ds.task,
                                   state_names=state_names, dataset_hash=ds.hash)
    path = critic.save(out / "critic.pt", dataset_hash=ds.hash)
    metrics.update(dataset=str(ds.root), dataset_hash=ds.hash, split_by=by, val_episodes=split.val_episodes,
                   val_variants=split.val_variants, wall_time_s=time.time() - t0, config=cfg)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2, default=str))
    print(f"critic {critic_cfg['name']}: val spearman {metrics.get('val_spearman', float('nan')):.3f} "
          f"(a perfect ordering: {metrics.get('val_spearman_ceiling', float('nan')):.3f}), auroc {metrics.get('val_auroc', float('nan')):.3f}, r2 {metrics.get('val_r2', float('nan')):.3f}")
    print(f"checkpoint: {path}")
    return path, metrics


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


train_critic_main = hydra_command("train_critic", train_critic_from_config, "rerank-train-critic")
train_policy_main = hydra_command("train_policy", train_policy_from_config, "rerank-train-policy")


if __name__ == "__main__":  # python -m rl.train is rerank-train-critic; rerank-train-policy has no module form
    train_critic_main()
