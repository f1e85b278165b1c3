"""Offline training of both critic variants: ``train_critic(cfg, train_td, val_td)``.

``train_td`` and ``val_td`` are decision-level TensorDicts of batch ``[N]`` (keys of
:mod:`rl.keys`), split by whole episodes or variants by the caller (never random rows: seed 000,
lesson 3). Every epoch records train and validation loss and, on the validation rows, R^2 and
Spearman of the predicted against the observed ``return_to_go`` and the AUROC of the predicted
value for the episode's ``success``. Optimiser: Adam with decoupled weight decay (AdamW; with
``weight_decay = 0`` it is plain Adam).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from typing import Any

import torch
from tensordict import TensorDictBase
from tqdm.auto import tqdm

from rl import keys
from rl.device import flush_denormals, resolve_device
from rl.envs.registry import TASKS
from rl.critics.config import CQLLatentConfig, CriticConfig, MCConfig
from rl.policies.features import task_frame as config_task_frame
from rl.policies.features import with_task_frame
from rl.critics.cql import cql_h_loss, polyak_update, td_target
from rl.critics.evaluation import value_report
from rl.critics.latent import LatentPlanCritic, next_decision_index
from rl.policies.layout import ObsLayout
from rl.critics.mc import MCCritic
from rl.critics.offline import OfflineCritic
from rl.data.table import column as table_column
from rl.data.table import gather
from rl.data.table import iter_chunks as table_chunks

CRITIC_CLASSES: dict[str, type[OfflineCritic]] = {"mc": MCCritic, "cql_latent": LatentPlanCritic}


def task_state_names(task: str) -> list[str] | None:
    """``block[i]`` for every entry of a registered task's flat state (``None`` for any other task)."""
    if task not in TASKS:
        return None
    return [f"{name}[{i}]" for name, size in TASKS[task].state_layout for i in range(size)]


def build_critic(cfg: CriticConfig, layout: ObsLayout, task_frame: Mapping[str, Any] | None = None) -> OfflineCritic:
    """An untrained critic of the configured variant; a ``chunk_frame`` left ``None`` is the task's
    (``task_frame``, else the task config of ``layout.task``)."""
    cfg = with_task_frame(cfg, task_frame if task_frame is not None else config_task_frame(layout.task))
    return CRITIC_CLASSES[cfg.name](cfg, layout)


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
    with flush_denormals():  # tiny gradients slow CPU steps many-fold (rl.device.flush_denormals)
        return _train_critic(cfg, train_td, val_td, progress=progress, logger=logger, task=task, state_names=state_names,
                             dataset_hash=dataset_hash, task_frame=task_frame)


def _train_critic(cfg, train_td, val_td, *, progress, logger, task, state_names, dataset_hash, task_frame):
    cfg = with_task_frame(CriticConfig.coerce(cfg), task_frame if task_frame is not None else config_task_frame(task))
    _check_decisions(train_td, cfg, "train_td")
    if state_names is None:
        state_names = task_state_names(task)
    layout = ObsLayout.from_decisions(train_td, task=task, state_names=state_names)
    if val_td is not None and val_td.shape[0] > 0:
        _check_decisions(val_td, cfg, "val_td")
        ObsLayout.from_decisions(val_td, task=task, state_names=state_names).check(layout, what="val_td")
    else:
        val_td = None
    device = resolve_device(cfg.device)
    train_td = _on_cpu(train_td)
    val_td = None if val_td is None else _on_cpu(val_td)
    cuda = [device.index or 0] if device.type == "cuda" else []
    with torch.random.fork_rng(devices=cuda):  # seeded, without disturbing the caller's RNG
        torch.manual_seed(cfg.seed)
        critic = build_critic(cfg, layout)
        critic.fit_statistics(train_td)
        critic.dataset_hash = str(dataset_hash)
        loop = _Loop(cfg, progress, logger)
        if cfg.name == "mc":
            assert isinstance(critic, MCCritic)
            fit_td, stop_td = _stopping_split(train_td, cfg.stop_fraction, cfg.seed)
            with torch.no_grad():
                fit = _TensorRows.of(critic, fit_td, device)
                stop = None if stop_td is None else _TensorRows.of(critic, stop_td, device)
                val = None if val_td is None else _TensorRows.of(critic, val_td, device)
            _train_mc(critic, cfg, fit, stop, val, device, loop)
        else:
            assert isinstance(critic, LatentPlanCritic)
            _train_latent(critic, cfg, train_td, val_td, device, loop)
        loop.close()
    critic.eval()
    return critic, _metrics(cfg, loop, int(train_td.shape[0]), 0 if val_td is None else int(val_td.shape[0]), device)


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
    """:func:`train_critic` on rows ``train_rows`` / ``val_rows`` of a decision table that stays on
    disk (:func:`rl.data.table.decision_table`): the same critic, metrics and weights as
    ``train_critic(cfg, table[train_rows], table[val_rows])``, in memory bounded by a batch, a
    statistics chunk of ``stats_rows`` rows and the per-row index and target columns. The MC
    critic:

    * statistics: :meth:`MCCritic.fit_statistics_stream` over chunks of ``stats_rows`` training rows;
    * early stopping: the same held-back episodes, chosen from the training rows' episode column;
    * minibatches: the same seeded permutation, each batch's rows gathered from the table and
      turned into features (feature maps are per row, so a gathered row's features are the bits
      the in-memory path computes for the whole table and indexes);
    * validation: in consecutive chunks of ``eval_batch_size`` rows, as in memory.

    ``cql_latent`` streams alike (statistics, VAE batches, plan encoding and CQL batches read their
    rows' features from the table); its per-row backup scalars and frozen plans ``z`` / ``z'``
    (``latent_dim`` floats a row) stay in memory.
    """
    with flush_denormals():
        return _train_critic_stream(cfg, table, train_rows, val_rows, progress=progress, logger=logger, task=task,
                                    state_names=state_names, dataset_hash=dataset_hash, task_frame=task_frame,
                                    stats_rows=stats_rows)


def _train_critic_stream(cfg, table, train_rows, val_rows, *, progress, logger, task, state_names, dataset_hash,
                         task_frame, stats_rows):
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
        loop = _Loop(cfg, progress, logger)
        if isinstance(critic, MCCritic):
            critic.fit_statistics_stream(table_chunks(table.select(keys.OBS, keys.CHUNK, keys.RETURN_TO_GO), train_rows, stats_rows))
            held = _stopping_held(table_column(table, keys.EPISODE, train_rows).reshape(-1), cfg.stop_fraction, cfg.seed)
            fit_rows = train_rows if held is None else train_rows[~held]
            stop = None if held is None else _StreamRows(critic, table, train_rows[held], device)
            val = None if val_rows is None else _StreamRows(critic, table, val_rows, device)
            _train_mc(critic, cfg, _StreamRows(critic, table, fit_rows, device), stop, val, device, loop)
        else:
            assert isinstance(critic, LatentPlanCritic)
            critic.fit_statistics_stream(table_chunks(table.select(keys.OBS, keys.CHUNK), train_rows, stats_rows))
            train = _StreamTransitions(critic, table, train_rows, cfg, device)
            val_t = None if val_rows is None else _StreamTransitions(critic, table, val_rows, cfg, device)
            _fit_latent(critic, cfg, train, val_t, device, loop)
        loop.close()
    critic.eval()
    return critic, _metrics(cfg, loop, int(train_rows.numel()), 0 if val_rows is None else int(val_rows.numel()), device)


def _row_index(rows: torch.Tensor, table: TensorDictBase, what: str) -> torch.Tensor:
    """``rows`` as a 1-D int64 index of ``table``'s rows, checked (an empty or out-of-range index is an error)."""
    if not isinstance(rows, torch.Tensor) or rows.dtype.is_floating_point or rows.dim() != 1:
        raise ValueError(f"{what} must be a 1-D integer tensor of row numbers, got {type(rows).__name__} "
                         f"{getattr(rows, 'dtype', '')} {list(getattr(rows, 'shape', []))}")
    if rows.numel() == 0:
        raise ValueError(f"{what} is empty: the critic needs at least one training row")
    n = int(table.shape[0])
    if int(rows.min()) < 0 or int(rows.max()) >= n:
        raise ValueError(f"{what} holds row numbers outside [0, {n}) of the decision table")
    return rows.to(torch.int64)


def _metrics(cfg: CriticConfig, loop: "_Loop", train_rows: int, val_rows: int, device: torch.device) -> dict[str, Any]:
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
    if cfg.name == "cql_latent":
        vae_rows = [h for h in loop.history if h["phase"] == "vae"]
        metrics["vae_val_recon"] = vae_rows[-1]["val_recon"] if vae_rows else math.nan
    return metrics


# ----------------------------------------------------------------------------------- helpers
class _Loop:
    """Epoch bookkeeping: history, tqdm bar, logger, optimiser-step timing."""

    def __init__(self, cfg: CriticConfig, progress: bool, logger: Any | None) -> None:
        total = cfg.epochs + (cfg.vae_epochs if isinstance(cfg, CQLLatentConfig) else 0)  # the latent critic's VAE epochs first
        self.bar = tqdm(total=total, desc=f"critic[{cfg.name}]", disable=not progress, leave=False)
        self.logger = logger
        self.history: list[dict[str, Any]] = []
        self.step_time = 0.0
        self.samples = 0
        self.best_epoch: int | None = None  # set by early stopping: the epoch whose weights are kept

    def record(self, row: dict[str, Any]) -> None:
        self.history.append(row)
        epoch = len(self.history)
        if self.logger is not None:
            for name, value in row.items():
                if isinstance(value, (int, float)) and name != "epoch":
                    prefix = "vae/" if row.get("phase") == "vae" else ""
                    self.logger.log_scalar(prefix + name, float(value), step=epoch)
        postfix = {"loss": f"{row['train_loss']:.4g}"}
        if "val_spearman" in row:
            postfix["val_spearman"] = f"{row['val_spearman']:.3f}"
        self.bar.set_postfix(postfix)
        self.bar.update(1)

    def close(self) -> None:
        self.bar.close()


def _check_decisions(td: TensorDictBase, cfg: CriticConfig, what: str) -> None:
    required: list[Any] = [keys.STATE, keys.CHUNK, keys.RETURN_TO_GO]
    if cfg.name == "cql_latent":
        required += [keys.REWARD_K, keys.EXEC_LEN, keys.DONE_K, keys.EPISODE, keys.DECISION_T, keys.NEXT_STATE]
    have = set(td.keys(include_nested=True))
    missing = [k for k in required if k not in have]
    if missing:
        raise ValueError(f"{what} lacks key(s) {missing} needed to train critic {cfg.name!r}")
    if td.batch_dims != 1 or td.shape[0] == 0:
        raise ValueError(f"{what} must be a non-empty decision TensorDict [N], got batch size {list(td.batch_size)}")


def _on_cpu(td: TensorDictBase) -> TensorDictBase:
    """Statistics and features are built on the CPU, then moved to the training device."""
    return td if td.device is None or td.device.type == "cpu" else td.cpu()


def _optimiser(params: Any, lr: float, weight_decay: float) -> torch.optim.Optimizer:
    return torch.optim.AdamW(params, lr=lr, weight_decay=weight_decay)


def _step(opt: torch.optim.Optimizer, loss: torch.Tensor, params: list[torch.nn.Parameter], clip: float) -> None:
    opt.zero_grad(set_to_none=True)
    loss.backward()
    if clip > 0:
        torch.nn.utils.clip_grad_norm_(params, clip)
    opt.step()


def _batches(n: int, batch_size: int, generator: torch.Generator, device: torch.device) -> list[torch.Tensor]:
    return list(torch.randperm(n, generator=generator).to(device).split(batch_size))


def _success(td: TensorDictBase) -> torch.Tensor | None:
    return td.get(keys.SUCCESS).reshape(-1) if keys.SUCCESS in td.keys() else None


# ---------------------------------------------------------------------------------------- MC
def _stopping_held(episodes: torch.Tensor, fraction: float, seed: int) -> torch.Tensor | None:
    """Which rows (by their episode ids) are held back for early stopping: ``fraction`` of the
    training *episodes*, whole and seeded; ``None`` when none are."""
    if fraction <= 0:
        return None
    unique = torch.unique(episodes)
    n_stop = int(round(fraction * unique.numel()))
    if n_stop < 1 or n_stop >= unique.numel():
        return None
    perm = torch.randperm(unique.numel(), generator=torch.Generator().manual_seed(seed + 7919))
    return torch.isin(episodes, unique[perm[:n_stop]])


def _stopping_split(td: TensorDictBase, fraction: float, seed: int) -> tuple[TensorDictBase, TensorDictBase | None]:
    """Hold back ``fraction`` of the training *episodes* (whole episodes, seeded) for early stopping."""
    if fraction <= 0 or keys.EPISODE not in td.keys():
        return td, None
    held = _stopping_held(td.get(keys.EPISODE).reshape(-1), fraction, seed)
    return (td, None) if held is None else (td[~held], td[held])


class _TensorRows:
    """MC rows held in memory: critic inputs ``x [N, in]``, returns ``y [N]``, success ``[N]`` or ``None``."""

    def __init__(self, x: torch.Tensor, y: torch.Tensor, success: torch.Tensor | None, fold: torch.Tensor | None = None) -> None:
        self.x, self.returns, self.success, self.fold = x, y, success, fold
        self.n = int(x.shape[0])

    @classmethod
    def of(cls, critic: MCCritic, td: TensorDictBase, device: torch.device) -> "_TensorRows":
        fold = _fold(td.get(keys.EPISODE)) if keys.EPISODE in td.keys() else None
        return cls(critic.inputs(td).to(device), td.get(keys.RETURN_TO_GO).float().reshape(-1).to(device), _success(td), fold)

    def fold_of(self, idx: torch.Tensor) -> torch.Tensor | None:
        return None if self.fold is None else self.fold[idx.cpu()]

    def batch(self, idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.x[idx], self.returns[idx]

    def part(self, start: int, stop: int) -> tuple[torch.Tensor, torch.Tensor]:
        return self.x[start:stop], self.returns[start:stop]


class _StreamRows:
    """MC rows ``rows`` of a table on disk: each batch gathered and featurised when asked for.

    Not a torchrl sampler: those draw their own permutations, and the batches must be the in-memory
    path's ``randperm(n, generator).split(batch_size)`` for the weights to be the same.
    """

    def __init__(self, critic: MCCritic, table: TensorDictBase, rows: torch.Tensor, device: torch.device) -> None:
        self.critic, self.rows, self.device = critic, rows, device
        self.table = table.select(keys.OBS, keys.CHUNK)  # all the features read: one gather per leaf, no more
        self.n = int(rows.numel())
        self.returns = table_column(table, keys.RETURN_TO_GO, rows).float().reshape(-1).to(device)
        self.success = table_column(table, keys.SUCCESS, rows).reshape(-1) if keys.SUCCESS in table.keys() else None
        self.fold = _fold(table_column(table, keys.EPISODE, rows)) if keys.EPISODE in table.keys() else None

    def fold_of(self, idx: torch.Tensor) -> torch.Tensor | None:
        return None if self.fold is None else self.fold[idx.cpu()]

    @torch.no_grad()
    def _inputs(self, rows: torch.Tensor) -> torch.Tensor:
        return self.critic.inputs(gather(self.table, rows)).to(self.device)

    def batch(self, idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        idx = idx.cpu()
        return self._inputs(self.rows[idx]), self.returns[idx.to(self.returns.device)]

    def part(self, start: int, stop: int) -> tuple[torch.Tensor, torch.Tensor]:
        return self._inputs(self.rows[start:stop]), self.returns[start:stop]


_Rows = _TensorRows | _StreamRows


def _fold(episodes: torch.Tensor) -> torch.Tensor:
    """The cross-fitting fold of each row, ``episode % 2`` (whole episodes in one fold)."""
    return (episodes.reshape(-1).long() % 2).cpu()
#: the MC critic's trained modules in its state_dict (early stopping keeps their best epoch)
_TRAINED_PREFIXES = ("ensemble.", "baseline.")


def _train_mc(
    critic: MCCritic,
    cfg: MCConfig,
    fit: _Rows,
    stop: _Rows | None,
    val: _Rows | None,
    device: torch.device,
    loop: _Loop,
) -> None:
    critic.to(device)
    gen = torch.Generator().manual_seed(cfg.seed)
    if not critic.advantage:
        _fit_mc_stage(critic, cfg, fit, stop, val, device, loop, gen, "mc")
        return
    # target=advantage: the baseline first, with its own early stopping (fit jointly, V memorises
    # each training state's one observed return and leaves the chunk head nothing to explain),
    # then the chunk head on the frozen baseline's residuals
    for stage in ("baseline", "advantage"):
        critic.stage = stage
        _fit_mc_stage(critic, cfg, fit, stop, val, device, loop, gen, stage)
    critic.stage = "all"


def _fit_mc_stage(critic: MCCritic, cfg: MCConfig, fit: _Rows, stop: _Rows | None, val: _Rows | None,
                  device: torch.device, loop: _Loop, gen: torch.Generator, phase: str) -> None:
    """Epochs of minibatch steps on ``critic.parameters_to_train()``, early-stopped on ``stop``."""
    params = critic.parameters_to_train()
    opt = _optimiser(params, cfg.lr, cfg.weight_decay)
    k, n = critic.ensemble_size, fit.n
    best_loss, best_epoch, best_state = math.inf, 0, None
    for epoch in range(cfg.epochs):
        critic.train()
        start, total = time.perf_counter(), 0.0
        for idx in _batches(n, cfg.batch_size, gen, device):
            weights = None
            if cfg.bootstrap and k > 1:
                weights = torch.poisson(torch.ones(k, idx.numel()), generator=gen).to(device)
            x, y = fit.batch(idx)
            loss = critic.loss(x, y, weights, fold=fit.fold_of(idx))
            _step(opt, loss, params, cfg.grad_clip_norm)
            total += float(loss.detach()) * idx.numel()
        loop.step_time += time.perf_counter() - start
        loop.samples += n
        row: dict[str, Any] = {"phase": phase, "epoch": epoch + 1, "train_loss": total / n}
        if stop is not None:
            stop_loss = _mean_loss(critic, cfg, stop)
            row["stop_loss"] = stop_loss
            if stop_loss < best_loss:
                best_loss, best_epoch = stop_loss, epoch + 1
                best_state = {name: t.detach().clone() for name, t in critic.state_dict().items()
                              if name.startswith(_TRAINED_PREFIXES)}
        if val is not None:
            row.update(_eval_mc(critic, cfg, val))
        loop.record(row)
        if stop is not None and epoch + 1 - best_epoch >= cfg.patience:
            break
    if best_state is not None:  # keep the epoch the stopping set liked best, not the last one
        critic.load_state_dict(best_state, strict=False)
        loop.best_epoch = best_epoch


@torch.no_grad()
def _mean_loss(critic: MCCritic, cfg: MCConfig, rows: _Rows, preds: list[torch.Tensor] | None = None) -> float:
    """The mean loss over ``rows``, in consecutive batches of ``eval_batch_size``; appends each
    batch's ensemble-mean prediction to ``preds`` when given."""
    critic.eval()
    total = 0.0
    for start in range(0, rows.n, cfg.eval_batch_size):
        xb, yb = rows.part(start, min(rows.n, start + cfg.eval_batch_size))
        if preds is not None:
            preds.append(critic.member_values(xb).mean(0))
        fold = None if rows.fold is None else rows.fold[start : start + xb.shape[0]]
        total += float(critic.loss(xb, yb, fold=fold)) * xb.shape[0]
    return total / max(rows.n, 1)


@torch.no_grad()
def _eval_mc(critic: MCCritic, cfg: MCConfig, rows: _Rows) -> dict[str, float]:
    preds: list[torch.Tensor] = []
    loss = _mean_loss(critic, cfg, rows, preds)
    report = value_report(torch.cat(preds), rows.returns, rows.success)
    return {"val_loss": loss, **{f"val_{k}": v for k, v in report.items()}}


# ---------------------------------------------------------------------------------- latent CQL
#: the per-row columns of the latent critic's backup (a few bytes a row, held in memory)
_BACKUP_COLUMNS = (keys.RETURN_TO_GO, keys.REWARD_K, keys.EXEC_LEN, keys.DONE_K, keys.EPISODE, keys.DECISION_T)


class _Transitions:
    """Decision rows for the latent critic on one device: the per-row backup scalars (returns,
    reward, discount ``gamma^k``, done, the successor's row, success) and, once :meth:`encode` ran,
    the plans ``z`` / ``z'``; the standardised features through :meth:`features`, :meth:`obs_at`
    and :meth:`next_obs_at` (held in memory by :class:`_TensorTransitions`, read from a table on disk
    by :class:`_StreamTransitions`)."""

    def __init__(self, td: TensorDictBase, cfg: CQLLatentConfig, device: torch.device) -> None:
        self.returns = td.get(keys.RETURN_TO_GO).float().reshape(-1).to(device)
        self.reward = td.get(keys.REWARD_K).float().reshape(-1).to(device)
        k = td.get(keys.EXEC_LEN).reshape(-1)
        self.discount = (cfg.gamma ** k.double()).float().to(device)
        self.done = td.get(keys.DONE_K).reshape(-1).bool().to(device)
        self.next_index = next_decision_index(td.get(keys.EPISODE), td.get(keys.DECISION_T), k).to(device)
        success = _success(td)
        self.success = None if success is None else success.to(device)
        self.device = device
        self.z: torch.Tensor | None = None
        self.z_next: torch.Tensor | None = None

    def __len__(self) -> int:
        return int(self.returns.shape[0])

    def features(self, idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(x_obs, x_chunk)`` of rows ``idx``."""
        raise NotImplementedError

    def obs_at(self, idx: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def next_obs_at(self, idx: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def check_discount(self, gamma: float, what: str) -> None:
        """``return_to_go = reward_k + gamma^k (1 - done_k) return_to_go(next)`` must hold where the next row exists."""
        has = self.next_index >= 0
        if not has.any():
            return
        nxt = self.next_index[has]
        backed_up = self.reward[has] + self.discount[has] * (~self.done[has]).float() * self.returns[nxt]
        err = float((backed_up - self.returns[has]).abs().max())
        tol = 1e-3 * max(1.0, float(self.returns.abs().max()))
        if err > tol:
            raise ValueError(
                f"{what}: return_to_go != reward_k + gamma**k * return_to_go(next decision) with "
                f"CriticConfig.gamma={gamma} (max error {err:.4g} > {tol:.2g}); gamma must equal the "
                "discount the dataset's returns and reward_k were computed with"
            )

    @torch.no_grad()
    def encode(self, critic: LatentPlanCritic, batch_size: int) -> None:
        """Freeze each row's plan ``z = tanh(mu_q)`` and its successor's ``z'`` (prior mean where none)."""
        vae = critic.vae
        z, prior_mean = [], []
        for s in range(0, len(self), batch_size):
            idx = torch.arange(s, min(len(self), s + batch_size), device=self.device)
            z.append(vae.encode_mean(*self.features(idx)))
            prior_mean.append(torch.tanh(vae.prior_params(self.next_obs_at(idx))[0]))
        has = (self.next_index >= 0).unsqueeze(-1)
        self.z = torch.cat(z)
        self.z_next = torch.where(has, self.z[self.next_index.clamp_min(0)], torch.cat(prior_mean))


class _TensorTransitions(_Transitions):
    """:class:`_Transitions` with every row's features computed once and held on the device."""

    def __init__(self, critic: LatentPlanCritic, td: TensorDictBase, cfg: CQLLatentConfig, device: torch.device) -> None:
        f = critic.features
        with torch.no_grad():
            x_obs, x_chunk = f.decision_features(td)
            self.obs = x_obs.to(device)
            self.chunk = x_chunk.to(device)
            self.next_obs = f.obs(_next_group(td, f.needs_pose, f.use_joints)).to(device)
        super().__init__(td, cfg, device)

    def features(self, idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.obs[idx], self.chunk[idx]

    def obs_at(self, idx: torch.Tensor) -> torch.Tensor:
        return self.obs[idx]

    def next_obs_at(self, idx: torch.Tensor) -> torch.Tensor:
        return self.next_obs[idx]


class _StreamTransitions(_Transitions):
    """:class:`_Transitions` of rows ``rows`` of a table on disk: the backup scalars and plans in
    memory (a few bytes a row), the features gathered (``pread``) and computed per batch."""

    def __init__(self, critic: LatentPlanCritic, table: TensorDictBase, rows: torch.Tensor, cfg: CQLLatentConfig,
                 device: torch.device) -> None:
        f = critic.features
        _next_group(table, f.needs_pose, f.use_joints)  # the same check, before any training
        self.critic, self.rows = critic, rows
        self.now = table.select(keys.OBS, keys.CHUNK)
        self.next = table.select(keys.NEXT_OBS)
        small = [c for c in (*_BACKUP_COLUMNS, keys.SUCCESS) if c in table.keys()]
        super().__init__(gather(table.select(*small), rows), cfg, device)

    def _read(self, part: TensorDictBase, idx: torch.Tensor) -> TensorDictBase:
        return gather(part, self.rows[idx.cpu()])

    @torch.no_grad()
    def features(self, idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x_obs, x_chunk = self.critic.features.decision_features(self._read(self.now, idx))
        return x_obs.to(self.device), x_chunk.to(self.device)

    @torch.no_grad()
    def obs_at(self, idx: torch.Tensor) -> torch.Tensor:
        return self.critic.features.obs(self._read(self.now.select(keys.OBS), idx).get(keys.OBS)).to(self.device)

    @torch.no_grad()
    def next_obs_at(self, idx: torch.Tensor) -> torch.Tensor:
        f = self.critic.features
        return f.obs(_next_group(self._read(self.next, idx), f.needs_pose, f.use_joints)).to(self.device)


def _next_group(td: TensorDictBase, needs_pose: bool, needs_joints: bool) -> TensorDictBase:
    group = td.get(keys.NEXT_OBS)
    for name, needed in (("pose", needs_pose), ("joints", needs_joints)):
        if needed and name not in group.keys():
            raise ValueError(f"the latent critic's features use {name}, so the data needs ('next_obs', {name!r})")
    return group


def _cql_batch_loss(
    critic: LatentPlanCritic, cfg: CQLLatentConfig, data: _Transitions, idx: torch.Tensor, gen: torch.Generator,
    obs: torch.Tensor | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """CQL(H) loss of rows ``idx``; ``obs``: their standardised observations when already at hand."""
    assert data.z is not None and data.z_next is not None
    obs = data.obs_at(idx) if obs is None else obs
    z = data.z[idx]
    b, m, latent = idx.numel(), cfg.cql_num_random, critic.latent_dim
    with torch.no_grad():
        next_q = critic.q_features(data.next_obs_at(idx), data.z_next[idx], target=True)  # [2, B]
        target = td_target(data.reward[idx], data.discount[idx], data.done[idx], next_q)
    z_random = (torch.rand(b, m, latent, generator=gen) * 2 - 1).to(obs.device)
    obs_all = torch.cat([obs, obs.unsqueeze(1).expand(b, m, obs.shape[-1]).reshape(b * m, -1)])
    q_all = critic.q_features(obs_all, torch.cat([z, z_random.reshape(b * m, latent)]))  # one forward
    q_data, q_random = q_all[:, :b], q_all[:, b:].reshape(-1, b, m)
    return cql_h_loss(q_data, q_random, target, cql_weight=cfg.cql_weight, temperature=cfg.cql_temperature)


def _train_latent(
    critic: LatentPlanCritic,
    cfg: CQLLatentConfig,
    train_td: TensorDictBase,
    val_td: TensorDictBase | None,
    device: torch.device,
    loop: _Loop,
) -> None:
    _fit_latent(critic, cfg, _TensorTransitions(critic, train_td, cfg, device),
                None if val_td is None else _TensorTransitions(critic, val_td, cfg, device), device, loop)


def _fit_latent(
    critic: LatentPlanCritic,
    cfg: CQLLatentConfig,
    train: _Transitions,
    val: _Transitions | None,
    device: torch.device,
    loop: _Loop,
) -> None:
    train.check_discount(cfg.gamma, "train_td")
    critic.to(device)
    gen = torch.Generator().manual_seed(cfg.seed)
    n = len(train)

    # phase 1: plan VAE warm start (BC of the decoder, prior over plans)
    vae_params = list(critic.vae.parameters())
    opt_vae = _optimiser(vae_params, cfg.vae_lr, cfg.weight_decay)
    kl = {"kl_weight": cfg.kl_weight, "kl_balance": cfg.kl_balance}
    for epoch in range(cfg.vae_epochs):
        critic.train()
        start, total = time.perf_counter(), 0.0
        for idx in _batches(n, cfg.batch_size, gen, device):
            loss, _ = critic.vae.loss(*train.features(idx), **kl)
            _step(opt_vae, loss, vae_params, cfg.grad_clip_norm)
            total += float(loss.detach()) * idx.numel()
        loop.step_time += time.perf_counter() - start
        loop.samples += n
        row: dict[str, Any] = {"phase": "vae", "epoch": epoch + 1, "train_loss": total / n}
        if val is not None:
            row.update(_eval_vae(critic, cfg, val))
        loop.record(row)

    # phase 2: the VAE is fixed from here on; encode every decision once, CQL(H) on the twin Q nets
    critic.eval()
    train.encode(critic, cfg.eval_batch_size)
    if val is not None:
        val.encode(critic, cfg.eval_batch_size)
    q_params = list(critic.q.parameters())
    opt_q = _optimiser(q_params, cfg.lr, cfg.weight_decay)
    for epoch in range(cfg.epochs):
        critic.train()
        start, total = time.perf_counter(), 0.0
        for idx in _batches(n, cfg.batch_size, gen, device):
            loss, _ = _cql_batch_loss(critic, cfg, train, idx, gen)
            _step(opt_q, loss, q_params, cfg.grad_clip_norm)
            polyak_update(critic.q_target, critic.q, cfg.tau)
            total += float(loss.detach()) * idx.numel()
        loop.step_time += time.perf_counter() - start
        loop.samples += n
        row = {"phase": "cql", "epoch": cfg.vae_epochs + epoch + 1, "train_loss": total / n}
        if val is not None:
            row.update(_eval_latent(critic, cfg, val, gen))
        loop.record(row)


@torch.no_grad()
def _eval_vae(critic: LatentPlanCritic, cfg: CQLLatentConfig, val: _Transitions) -> dict[str, float]:
    critic.eval()
    sums = {"val_loss": 0.0, "val_recon": 0.0, "val_kl": 0.0}
    for start in range(0, len(val), cfg.eval_batch_size):
        obs, chunk = val.features(torch.arange(start, min(len(val), start + cfg.eval_batch_size), device=val.device))
        loss, info = critic.vae.loss(obs, chunk, kl_weight=cfg.kl_weight, kl_balance=cfg.kl_balance, sample=False)
        rows = obs.shape[0]
        sums["val_loss"] += float(loss) * rows
        sums["val_recon"] += float(info["recon"]) * rows
        sums["val_kl"] += float(info["kl"]) * rows
    return {k: v / len(val) for k, v in sums.items()}


@torch.no_grad()
def _eval_latent(critic: LatentPlanCritic, cfg: CQLLatentConfig, val: _Transitions, gen: torch.Generator) -> dict[str, float]:
    critic.eval()
    preds, loss_sum, gap_sum, td_sum = [], 0.0, 0.0, 0.0
    n = len(val)
    for start in range(0, n, cfg.eval_batch_size):
        idx = torch.arange(start, min(n, start + cfg.eval_batch_size), device=val.device)
        obs = val.obs_at(idx)
        loss, info = _cql_batch_loss(critic, cfg, val, idx, gen, obs)
        assert val.z is not None
        preds.append(critic.q_features(obs, val.z[idx]).min(dim=0).values)
        loss_sum += float(loss) * idx.numel()
        gap_sum += float(info["q_gap"]) * idx.numel()
        td_sum += float(info["td"]) * idx.numel()
    report = value_report(torch.cat(preds), val.returns, val.success)
    return {
        "val_loss": loss_sum / n,
        "val_td": td_sum / n,
        "val_q_gap": gap_sum / n,
        **{f"val_{k}": v for k, v in report.items()},
    }
