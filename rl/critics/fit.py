"""Train a critic on a dataset folder, as ``rerank-train-critic`` does (see :mod:`rl.critics.train`).

It holds out whole episodes (or whole variants), trains, writes ``critic.pt`` and ``metrics.json``
into the run folder and prints where they are.

Training streams: rows are read from the dataset's consolidated memmap decision table
(:func:`rl.data.table.decision_table`, built once per dataset version and cached in the dataset
folder) by :func:`rl.critics.train.train_critic_stream`, with the split chosen from the table's
episode / variant columns alone (:func:`rl.data.dataset.split_mask`), so memory does not grow
with the dataset beyond a few bytes a row; the critic, metrics and weights are those of the
in-memory path (``choose_split`` then :func:`rl.critics.train.train_critic`).
"""

from __future__ import annotations

import dataclasses
import math

import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from rl import keys
from rl.config import plain, typed
from rl.critics.config import CriticConfig
from rl.critics.train import train_critic_stream
from rl.critics.train_config import TrainCriticConfig
from rl.critics.within_state import estimate, summary, verdict
from rl.data.dataset import EpisodeDataset, open_datasets, split_mask
from rl.data.table import column, decision_table
from rl.outputs import run_dir, write_json
from rl.threads import config_threads, set_torch_threads


def _logger(kind: str, out: Path):
    if kind in (None, "none"):
        return None
    from torchrl.record.loggers import get_logger

    return get_logger(kind, logger_name=str(out / "logs"), experiment_name="train")


def split_by_for(ds: EpisodeDataset, split_by: str) -> str:
    """``split_by``, with ``"auto"`` resolved: by variant when the data has >= 4 variants, else by episode."""
    if split_by != "auto":
        return split_by
    return "variant" if len(set(ds.manifest.get("variant_ids", []))) >= 4 else "episode"


def choose_split(ds: EpisodeDataset, split_by: str, val_fraction: float, seed: int):
    by = split_by_for(ds, split_by)
    return by, ds.split(by=by, val_fraction=val_fraction, seed=seed)


def choose_split_rows(table, by: str, val_fraction: float, seed: int) -> tuple[torch.Tensor, torch.Tensor, list[int], list[int]]:
    """``(train rows, val rows, val episodes, val variants)`` of a decision table: the rows
    :func:`choose_split` puts in each part, chosen from the episode / variant columns alone."""
    variants = column(table, keys.VARIANT) if by == "variant" and keys.VARIANT in table.keys() else None
    mask, val_eps, val_vars = split_mask(column(table, keys.EPISODE), variants, by, val_fraction, seed)
    return (~mask).nonzero().reshape(-1), mask.nonzero().reshape(-1), val_eps, val_vars


def train_critic_from_config(cfg: TrainCriticConfig | Mapping[str, Any]) -> tuple[Path, dict]:
    """Train ``cfg.critic`` on ``cfg.dataset`` (a folder, or a list of folders trained on together);
    write ``critic.pt`` and ``metrics.json`` into the run folder. Returns ``(checkpoint path, metrics)``.

    ``cfg``: the command's config (:class:`~rl.critics.train_config.TrainCriticConfig`), or a
    mapping of its fields, typed with the schema's defaults (an unknown key is a ``ValueError``;
    ``within_state`` left out runs the schema's estimate: ``{"states": 0}`` skips it)."""
    cfg = typed(TrainCriticConfig, cfg)
    set_torch_threads(config_threads(cfg, training=True))  # one training process
    ds = open_datasets(cfg.dataset)  # a folder, or a list of folders trained on together
    by = split_by_for(ds, str(cfg.split_by))
    val_fraction, split_seed = float(cfg.val_fraction), int(cfg.split_seed)
    critic_cfg = CriticConfig.coerce(cfg.critic)  # typed already, unless it names no variant (then mc)
    if abs(float(critic_cfg.gamma) - float(ds.manifest["gamma"])) > 1e-12:
        print(f"critic.gamma {critic_cfg.gamma} differs from the dataset's {ds.manifest['gamma']}: using the dataset's")
    critic_cfg = dataclasses.replace(
        critic_cfg, seed=int(cfg.seed), gamma=float(ds.manifest["gamma"])
    )  # seed overrides critic.seed
    out = run_dir(cfg)
    state_names = [
        f"{name}[{i}]" for name, size in ds.manifest.get("state_layout", []) for i in range(size)
    ] or None  # as collected
    t0 = time.time()
    # the frame of the task config the data was collected with, where it names one (else the
    # task's config in this package, see rl.critics.config.task_frame)
    collected = ds.manifest.get("task_config") or {}
    frame = {k: collected[k] for k in ("chunk_frame", "object_block") if collected.get(k)} or None
    common = dict(
        progress=bool(cfg.progress),
        logger=_logger(str(cfg.logger), out),
        task=ds.task,
        state_names=state_names,
        dataset_hash=ds.hash,
        task_frame=frame,
    )
    table = decision_table(ds)  # streamed from the memmap table: memory bounded whatever the dataset size
    train_rows, val_rows, val_episodes, val_variants = choose_split_rows(table, by, val_fraction, split_seed)
    critic, metrics = train_critic_stream(critic_cfg, table, train_rows, val_rows, **common)
    path = critic.save(out / "critic.pt", dataset_hash=ds.hash)
    ws = cfg.within_state
    if ws.states > 0:  # before deployment: does it order candidates at one state? (rl.critics.within_state)
        metrics["within_state"] = estimate(critic, ds, val_episodes, ws, seed=int(cfg.seed))
        critic.within_state = summary(metrics["within_state"])  # in the checkpoint: the safe selector reads it
        path = critic.save(out / "critic.pt", dataset_hash=ds.hash)
    metrics.update(
        dataset=ds.manifest.get("sources", str(ds.root)),
        dataset_hash=ds.hash,
        split_by=by,
        val_episodes=val_episodes,
        val_variants=val_variants,
        wall_time_s=time.time() - t0,
        config=plain(cfg),
        critic_config=critic.cfg.to_dict(),
    )
    write_json(out / "metrics.json", metrics)

    def fmt(key: str) -> str:
        value = metrics.get(key)
        return "n/a" if value is None or not math.isfinite(value) else f"{value:.3f}"

    print(
        f"critic {critic_cfg.name}: val spearman {fmt('val_spearman')} (a perfect ordering: {fmt('val_spearman_ceiling')}), "
        f"auroc {fmt('val_auroc')}, r2 {fmt('val_r2')}"
    )
    if "within_state" in metrics:
        print_within_state(metrics["within_state"], who=f"critic {critic_cfg.name}")
    print(f"checkpoint: {path}")
    return path, metrics


def print_within_state(ws: dict, who: str) -> None:
    """The estimate's line, and its warning where it does not show the critic better than random."""
    print(within_state_line(ws))
    warning = None if ws.get("skipped") else verdict(ws, who=who)
    if warning:
        print(warning)


def within_state_line(ws: dict) -> str:
    """One line of the within-state estimate for the training log."""
    if ws.get("skipped"):
        return f"within-state ranking: not measured ({ws['skipped']})"
    if not ws.get("informative_states"):
        return (
            f"within-state ranking: no informative state among {ws.get('states_branched', 0)} branched "
            f"({ws.get('examined_states', 0)} examined)"
        )

    def f(k: str) -> str:
        lo, hi = ws[k + "_ci"]
        return f"{k} {ws[k]:.3f} [{lo:.3f}, {hi:.3f}]"

    noise = ", common noise" if ws.get("common_noise") else ""
    return (
        f"within-state ranking on {ws['informative_states']} held-out states ({ws['n']} candidates, "
        f"{ws['rollouts']} rollouts each{noise}): "
        + ", ".join(f(k) for k in ("within_state_spearman", "top1_agreement", "regret_ratio"))
    )
