"""Train a critic on a dataset folder, as ``rerank-train-critic`` does (see :mod:`rl.critics.train`).

It holds out whole episodes (or whole variants), trains, writes ``critic.pt`` and ``metrics.json``
into the run folder and prints where they are.
"""

from __future__ import annotations

import math

import time
from pathlib import Path

import torch

from rl.critics.train import train_critic
from rl.data.dataset import EpisodeDataset, open_datasets
from rl.outputs import run_dir, write_json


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
    torch.set_num_threads(int(cfg.get("torch_threads", 2)))
    ds = open_datasets(cfg["dataset"])  # a folder, or a list of folders trained on together
    by, split = choose_split(ds, cfg.get("split_by", "episode"), float(cfg.get("val_fraction", 0.2)), int(cfg.get("split_seed", 0)))
    critic_cfg = dict(cfg["critic"])
    critic_cfg["seed"] = int(cfg.get("seed", critic_cfg.get("seed", 0)))
    if abs(float(critic_cfg.get("gamma", ds.manifest["gamma"])) - float(ds.manifest["gamma"])) > 1e-12:
        print(f"critic.gamma {critic_cfg.get('gamma')} differs from the dataset's {ds.manifest['gamma']}: using the dataset's")
    critic_cfg["gamma"] = float(ds.manifest["gamma"])
    out = run_dir(cfg)
    state_names = [f"{name}[{i}]" for name, size in ds.manifest.get("state_layout", []) for i in range(size)] or None  # as collected
    t0 = time.time()
    # the frame of the task config the data was collected with, where it names one (else the
    # task's config in this package, see rl.critics.config.task_frame)
    collected = ds.manifest.get("task_config") or {}
    frame = {k: collected[k] for k in ("chunk_frame", "object_block") if collected.get(k)} or None
    critic, metrics = train_critic(critic_cfg, split.train, split.val, progress=bool(cfg.get("progress", True)),
                                   logger=_logger(cfg.get("logger", "csv"), out), task=ds.task,
                                   state_names=state_names, dataset_hash=ds.hash, task_frame=frame)
    path = critic.save(out / "critic.pt", dataset_hash=ds.hash)
    metrics.update(dataset=ds.manifest.get("sources", str(ds.root)), dataset_hash=ds.hash, split_by=by, val_episodes=split.val_episodes,
                   val_variants=split.val_variants, wall_time_s=time.time() - t0, config=cfg,
                   critic_config=critic.cfg.to_dict())
    write_json(out / "metrics.json", metrics)
    def fmt(key: str) -> str:
        value = metrics.get(key)
        return "n/a" if value is None or not math.isfinite(value) else f"{value:.3f}"

    print(f"critic {critic_cfg['name']}: val spearman {fmt('val_spearman')} (a perfect ordering: {fmt('val_spearman_ceiling')}), "
          f"auroc {fmt('val_auroc')}, r2 {fmt('val_r2')}")
    print(f"checkpoint: {path}")
    return path, metrics



