"""The MC ensemble's trainer (:class:`~rl.critics.mc.MCCritic`, ``critic=mc``): :func:`fit_mc`.

Each of the ``K`` members regresses the observed Monte Carlo return ``G = return_to_go`` of a
decision row from the row's features ``x = [obs features, chunk features]``, with the configured
loss (squared error or HL-Gauss), by minibatch AdamW (:mod:`rl.critics.train_loop`):

* statistics: :meth:`MCCritic.fit_statistics_stream` over chunks of ``stats_rows`` training rows
  (float64 moments merged with Chan's update, folded in once);
* bootstrap (``bootstrap`` and ``K > 1``): member ``k``'s loss on row ``i`` weighted by
  ``w_ki ~ Poisson(1)``, drawn per batch from the trainer's generator;
* early stopping (``stop_fraction > 0``): ``round(stop_fraction * E)`` of the ``E`` training
  *episodes*, whole and seeded (``seed + 7919``), are held back; after each epoch the mean loss on
  them is taken, training stops ``patience`` epochs after its minimum and the weights of that
  ``best_epoch`` are restored (the ensemble and the baseline; the normalisers are fixed);
* ``target="advantage"``: ``Q_k = V_k(s) + A_k(s, c)``: the state baselines first, with their own
  early stopping (fit jointly, ``V`` memorises each training state's one observed return and
  leaves the chunk head nothing to explain), then the chunk head on the frozen baselines'
  residuals; the baselines are cross-fitted, row ``i`` in fold ``episode % 2``;
* validation, every epoch: the mean loss and, of the ensemble-mean prediction against the
  observed return, R^2 and Spearman, and its AUROC for the episode's ``success``, in consecutive
  chunks of ``eval_batch_size`` rows.

Rows are read from the decision table per batch (:class:`_Rows`): gathered (``pread`` for a
memory-mapped table) and featurised when asked for; feature maps are per row, so the features of
a gathered row are those of the whole table, indexed.
"""

from __future__ import annotations

import math
import time
from typing import Any

import torch
from tensordict import TensorDictBase

from rl import keys
from rl.critics.config import MCConfig
from rl.critics.evaluation import value_report
from rl.critics.mc import MCCritic
from rl.critics.train_loop import Loop, batches, optimiser, step
from rl.data.table import column as table_column
from rl.data.table import gather
from rl.data.table import iter_chunks as table_chunks

#: the MC critic's trained modules in its state_dict (early stopping keeps their best epoch)
_TRAINED_PREFIXES = ("ensemble.", "baseline.")


def fit_mc(
    critic: MCCritic,
    cfg: MCConfig,
    table: TensorDictBase,
    train_rows: torch.Tensor,
    val_rows: torch.Tensor | None,
    device: torch.device,
    loop: Loop,
    stats_rows: int,
) -> None:
    """Fit ``critic`` in place on rows ``train_rows`` of the decision table ``table`` (its
    statistics included), validating on ``val_rows`` (``None``: no validation figures)."""
    critic.fit_statistics_stream(table_chunks(table.select(keys.OBS, keys.CHUNK, keys.RETURN_TO_GO), train_rows, stats_rows))
    held = None
    if keys.EPISODE in table.keys():
        held = stopping_held(table_column(table, keys.EPISODE, train_rows).reshape(-1), cfg.stop_fraction, cfg.seed)
    fit_rows = train_rows if held is None else train_rows[~held]
    stop = None if held is None else _Rows(critic, table, train_rows[held], device)
    val = None if val_rows is None else _Rows(critic, table, val_rows, device)
    _train_mc(critic, cfg, _Rows(critic, table, fit_rows, device), stop, val, device, loop)


def stopping_held(episodes: torch.Tensor, fraction: float, seed: int) -> torch.Tensor | None:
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


def _fold(episodes: torch.Tensor) -> torch.Tensor:
    """The cross-fitting fold of each row, ``episode % 2`` (whole episodes in one fold)."""
    return (episodes.reshape(-1).long() % 2).cpu()


class _Rows:
    """MC rows ``rows`` of a decision table: each batch gathered and featurised when asked for;
    returns ``[N]``, success ``[N]`` (or ``None``) and folds held in memory.

    Not a torchrl sampler: those draw their own permutations, and the batches must be
    ``randperm(n, generator).split(batch_size)`` for the weights to be the same however the rows are read.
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


def _train_mc(
    critic: MCCritic, cfg: MCConfig, fit: _Rows, stop: _Rows | None, val: _Rows | None, device: torch.device, loop: Loop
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


def _fit_mc_stage(
    critic: MCCritic,
    cfg: MCConfig,
    fit: _Rows,
    stop: _Rows | None,
    val: _Rows | None,
    device: torch.device,
    loop: Loop,
    gen: torch.Generator,
    phase: str,
) -> None:
    """Epochs of minibatch steps on ``critic.parameters_to_train()``, early-stopped on ``stop``."""
    params = critic.parameters_to_train()
    opt = optimiser(params, cfg.lr, cfg.weight_decay)
    k, n = critic.ensemble_size, fit.n
    best_loss, best_epoch, best_state = math.inf, 0, None
    for epoch in range(cfg.epochs):
        critic.train()
        start, total = time.perf_counter(), 0.0
        for idx in batches(n, cfg.batch_size, gen, device):
            weights = None
            if cfg.bootstrap and k > 1:
                weights = torch.poisson(torch.ones(k, idx.numel()), generator=gen).to(device)
            x, y = fit.batch(idx)
            loss = critic.loss(x, y, weights, fold=fit.fold_of(idx))
            step(opt, loss, params, cfg.grad_clip_norm)
            total += float(loss.detach()) * idx.numel()
        loop.step_time += time.perf_counter() - start
        loop.samples += n
        row: dict[str, Any] = {"phase": phase, "epoch": epoch + 1, "train_loss": total / n}
        if stop is not None:
            stop_loss = _mean_loss(critic, cfg, stop)
            row["stop_loss"] = stop_loss
            if stop_loss < best_loss:
                best_loss, best_epoch = stop_loss, epoch + 1
                best_state = {
                    name: t.detach().clone() for name, t in critic.state_dict().items() if name.startswith(_TRAINED_PREFIXES)
                }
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
