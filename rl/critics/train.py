"""Offline training of a critic on decision rows, whichever algorithm: ``train_critic_stream(cfg,
table, train_rows, val_rows)``, and ``train_critic(cfg, train_td, val_td)`` (the same code over one
in-memory table).

The rows are of a decision-level table of batch ``[N]`` (keys of :mod:`rl.keys`), split by whole
episodes or variants by the caller (never random rows: seed 000, lesson 3). This module is the
algorithm-independent front: it types the config, checks the rows and the keys the critic's
trainer needs (its registration's ``required_keys``), records the observation layout, seeds
``torch.manual_seed(cfg.seed)`` inside a forked RNG (the caller's RNG is left as it was), builds the
critic, and hands it to its registered trainer (:data:`rl.critics.registry.CRITICS`, ``train``:
:func:`rl.critics.train_mc.fit_mc`, :func:`rl.critics.train_latent.fit_latent`), which fits it in
place and records one history row per epoch (:class:`rl.critics.train_loop.Loop`). Every epoch
records train and validation loss and, on the validation rows, R^2 and Spearman of the predicted
against the observed ``return_to_go`` and the AUROC of the predicted value for the episode's
``success``. Optimiser: Adam with decoupled weight decay (AdamW; with ``weight_decay = 0`` it is
plain Adam).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import torch
from tensordict import TensorDictBase

from rl import keys
from rl.critics.config import CriticConfig
from rl.critics.offline import OfflineCritic
from rl.critics.registry import CRITICS
from rl.critics.train_loop import Loop
from rl.device import flush_denormals, resolve_device
from rl.envs.registry import TASKS
from rl.policies.features import task_frame as config_task_frame
from rl.policies.features import with_task_frame
from rl.policies.layout import ObsLayout


def task_state_names(task: str) -> list[str] | None:
    """``block[i]`` for every entry of a registered task's flat state (``None`` for any other task)."""
    if task not in TASKS:
        return None
    return [f"{name}[{i}]" for name, size in TASKS[task].state_layout for i in range(size)]


def build_critic(cfg: CriticConfig, layout: ObsLayout, task_frame: Mapping[str, Any] | None = None) -> OfflineCritic:
    """An untrained critic of the configured variant; a ``chunk_frame`` left ``None`` is the task's
    (``task_frame``, else the task config of ``layout.task``)."""
    cfg = with_task_frame(cfg, task_frame if task_frame is not None else config_task_frame(layout.task))
    return CRITICS.get(cfg.name).build(cfg, layout)


def train_critic(
    cfg: CriticConfig | Mapping[str, Any],
    train_td: TensorDictBase,
    val_td: TensorDictBase | None,
    *,
    progress: bool = True,
    logger: Any | None = None,
    task: str = "unknown",
    state_names: Sequence[str] | None = None,
    dataset_hash: str = "",
    task_frame: Mapping[str, Any] | None = None,
) -> tuple[OfflineCritic, dict[str, Any]]:
    """Train the critic ``cfg.name`` on decision rows; return ``(critic in eval mode, metrics)``.

    :func:`train_critic_stream` over one in-memory table, ``torch.cat([train_td, val_td])`` (the
    columns both hold), with the first ``len(train_td)`` rows for training and the rest for validation.

    A ``chunk_frame`` left ``None`` in ``cfg`` is the task's: ``task_frame`` when given (the task
    config the data was collected with), else ``configs/task/<task>.yaml``'s
    (:func:`rl.critics.config.task_frame`), else ``"absolute"``.

    Args:
        cfg: a :class:`CriticConfig` (or a dict / Hydra node of its variant's fields, typed by its
            ``name`` through that variant's schema: an unknown key is a ``ValueError``).
        train_td, val_td: decision TensorDicts ``[N]``; ``val_td`` may be ``None`` (no val metrics).
        progress: show a tqdm bar with the running validation Spearman.
        logger: optional torchrl logger (e.g. ``torchrl.record.loggers.CSVLogger``); every
            per-epoch scalar is sent through ``logger.log_scalar(name, value, step=epoch)``.
        task, state_names: recorded in the checkpoint's ``obs_layout``; the names default to the
            task's ``state_layout`` (``block[i]``) when ``task`` is one of :mod:`rl.envs`'s.
        dataset_hash: recorded in the checkpoint (``critic.save(path)`` writes it).

    Returns:
        ``metrics`` with the final epoch's ``train_loss``, ``val_loss``, ``val_mse``, ``val_r2``,
        ``val_spearman``, ``val_auroc``, the per-epoch ``history``, ``train_time_s``,
        ``train_samples_per_s`` (rows through the optimiser per second, evaluation excluded) and
        ``device``. With early stopping (MC, ``stop_fraction > 0``) the figures are those of the
        restored ``best_epoch``; ``cql_latent`` adds ``val_q_gap`` and ``vae_val_recon``.
    """
    cfg = CriticConfig.coerce(cfg)
    if state_names is None:
        state_names = task_state_names(task)
    table, train_rows, val_rows = _in_memory_table(cfg, train_td, val_td, task, state_names)
    return train_critic_stream(
        cfg,
        table,
        train_rows,
        val_rows,
        progress=progress,
        logger=logger,
        task=task,
        state_names=state_names,
        dataset_hash=dataset_hash,
        task_frame=task_frame,
    )


def _in_memory_table(
    cfg: CriticConfig, train_td: TensorDictBase, val_td: TensorDictBase | None, task: str, state_names: Sequence[str] | None
) -> tuple[TensorDictBase, torch.Tensor, torch.Tensor | None]:
    """``(table, train rows, val rows)``: ``train_td`` and ``val_td``, checked, as one CPU table."""
    _check_decisions(train_td, cfg, "train_td")
    layout = ObsLayout.from_decisions(train_td, task=task, state_names=state_names)
    train_td = _on_cpu(train_td)
    n = int(train_td.shape[0])
    if val_td is None or val_td.shape[0] == 0:
        return train_td, torch.arange(n), None
    _check_decisions(val_td, cfg, "val_td")
    ObsLayout.from_decisions(val_td, task=task, state_names=state_names).check(layout, what="val_td")
    val_td = _on_cpu(val_td)
    have_train = set(train_td.keys(include_nested=True, leaves_only=True))
    have_val = set(val_td.keys(include_nested=True, leaves_only=True))
    if (keys.EPISODE in have_train) != (keys.EPISODE in have_val):  # the training rows' episodes pick the stopping set
        raise ValueError(f"train_td and val_td must both hold or both lack {keys.EPISODE!r}")
    if have_train != have_val:  # the columns both hold (success is read of the validation rows alone)
        common = [k for k in train_td.keys(include_nested=True, leaves_only=True) if k in have_val]
        train_td, val_td = train_td.select(*common), val_td.select(*common)
    table = torch.cat([train_td, val_td])
    return table, torch.arange(n), torch.arange(n, n + int(val_td.shape[0]))


def train_critic_stream(
    cfg: CriticConfig | Mapping[str, Any],
    table: TensorDictBase,
    train_rows: torch.Tensor,
    val_rows: torch.Tensor | None,
    *,
    progress: bool = True,
    logger: Any | None = None,
    task: str = "unknown",
    state_names: Sequence[str] | None = None,
    dataset_hash: str = "",
    task_frame: Mapping[str, Any] | None = None,
    stats_rows: int = 8192,
) -> tuple[OfflineCritic, dict[str, Any]]:
    """:func:`train_critic` on rows ``train_rows`` / ``val_rows`` of a decision table that may stay
    on disk (:func:`rl.data.table.decision_table`): the same critic, metrics and weights as
    ``train_critic(cfg, table[train_rows], table[val_rows])``, in memory bounded by a batch, a
    statistics chunk of ``stats_rows`` rows and the per-row index and target columns.

    The critic's registered trainer reads its rows from the table (:mod:`rl.critics.train_mc`,
    :mod:`rl.critics.train_latent`): statistics over chunks of ``stats_rows`` training rows;
    minibatches from the same seeded permutation, each batch's rows gathered from the table and
    turned into features (feature maps are per row, so a gathered row's features are the bits
    computed for the whole table and indexed); validation in consecutive chunks of
    ``eval_batch_size`` rows. MC's early-stopping episodes are chosen from the training rows'
    episode column; ``cql_latent``'s per-row backup scalars and frozen plans ``z`` / ``z'``
    (``latent_dim`` floats a row) stay in memory.
    """
    with flush_denormals():  # tiny gradients slow CPU steps many-fold (rl.device.flush_denormals)
        return _train_critic_stream(
            cfg,
            table,
            train_rows,
            val_rows,
            progress=progress,
            logger=logger,
            task=task,
            state_names=state_names,
            dataset_hash=dataset_hash,
            task_frame=task_frame,
            stats_rows=stats_rows,
        )


def _train_critic_stream(
    cfg, table, train_rows, val_rows, *, progress, logger, task, state_names, dataset_hash, task_frame, stats_rows
):
    cfg = with_task_frame(CriticConfig.coerce(cfg), task_frame if task_frame is not None else config_task_frame(task))
    train_rows = _row_index(train_rows, table, "train_rows")
    val_rows = None if val_rows is None or val_rows.numel() == 0 else _row_index(val_rows, table, "val_rows")
    _check_decisions(table[:1], cfg, "the decision table")
    if state_names is None:
        state_names = task_state_names(task)
    layout = ObsLayout.from_decisions(table, task=task, state_names=state_names)
    device = resolve_device(cfg.device)
    cuda = [device.index or 0] if device.type == "cuda" else []
    with torch.random.fork_rng(devices=cuda):  # seeded, without disturbing the caller's RNG
        torch.manual_seed(cfg.seed)
        critic = build_critic(cfg, layout)
        critic.dataset_hash = str(dataset_hash)
        loop = Loop(cfg, progress, logger)
        CRITICS.get(cfg.name).function("train")(critic, cfg, table, train_rows, val_rows, device, loop, stats_rows)
        loop.close()
    critic.eval()
    return critic, _metrics(loop, int(train_rows.numel()), 0 if val_rows is None else int(val_rows.numel()), device)


def _row_index(rows: torch.Tensor, table: TensorDictBase, what: str) -> torch.Tensor:
    """``rows`` as a 1-D int64 index of ``table``'s rows, checked (an empty or out-of-range index is an error)."""
    if not isinstance(rows, torch.Tensor) or rows.dtype.is_floating_point or rows.dim() != 1:
        raise ValueError(
            f"{what} must be a 1-D integer tensor of row numbers, got {type(rows).__name__} "
            f"{getattr(rows, 'dtype', '')} {list(getattr(rows, 'shape', []))}"
        )
    if rows.numel() == 0:
        raise ValueError(f"{what} is empty: the critic needs at least one training row")
    n = int(table.shape[0])
    if int(rows.min()) < 0 or int(rows.max()) >= n:
        raise ValueError(f"{what} holds row numbers outside [0, {n}) of the decision table")
    return rows.to(torch.int64)


def _metrics(loop: Loop, train_rows: int, val_rows: int, device: torch.device) -> dict[str, Any]:
    metrics: dict[str, Any] = {k: math.nan for k in ("train_loss", "val_loss", "val_mse", "val_r2", "val_spearman", "val_auroc")}
    if loop.history:
        metrics.update(loop.history[-1])
    if loop.best_epoch is not None:  # early stopping restored an earlier epoch: report its row
        metrics.update(loop.history[loop.best_epoch - 1])
    metrics["best_epoch"] = loop.best_epoch
    metrics.pop("epoch", None)
    metrics.pop("phase", None)
    metrics.update(
        history=loop.history,
        epochs=len(loop.history),
        train_rows=train_rows,
        val_rows=val_rows,
        train_time_s=loop.step_time,
        train_samples_per_s=loop.samples / loop.step_time if loop.step_time > 0 else math.nan,
        device=str(device),
    )
    metrics.update(loop.extra)  # the trainer's own figures (cql_latent: vae_val_recon)
    return metrics


def _check_decisions(td: TensorDictBase, cfg: CriticConfig, what: str) -> None:
    required: list[Any] = [keys.STATE, keys.CHUNK, keys.RETURN_TO_GO, *CRITICS.get(cfg.name).extra("required_keys", ())]
    have = set(td.keys(include_nested=True))
    missing = [k for k in required if k not in have]
    if missing:
        raise ValueError(f"{what} lacks key(s) {missing} needed to train critic {cfg.name!r}")
    if td.batch_dims != 1 or td.shape[0] == 0:
        raise ValueError(f"{what} must be a non-empty decision TensorDict [N], got batch size {list(td.batch_size)}")


def _on_cpu(td: TensorDictBase) -> TensorDictBase:
    """Statistics and features are built on the CPU, then moved to the training device."""
    return td if td.device is None or td.device.type == "cpu" else td.cpu()
