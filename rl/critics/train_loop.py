"""What every critic's trainer shares: the epoch bookkeeping, the optimiser, one step, the minibatches.

* Optimiser: Adam with decoupled weight decay (AdamW; with ``weight_decay = 0`` it is plain
  Adam), one per parameter group a trainer fits.
* Step: ``zero_grad``, ``backward``, the global gradient norm clipped to ``grad_clip_norm``
  (``||g|| > c``: ``g <- g c / ||g||``; ``0`` disables), ``opt.step()``.
* Minibatches: each epoch a permutation ``randperm(n, generator=gen).split(batch_size)`` of the
  ``n`` rows from the trainer's one seeded generator, so the batches (and the weights) are the same
  however the rows are read (:func:`batches`).
* :class:`Loop`: one row a training epoch in ``history`` (``train_loss`` and the trainer's
  validation figures), sent to a torchrl logger and a tqdm bar over ``cfg.total_epochs()``; the
  seconds and rows spent in optimiser steps (evaluation excluded); ``best_epoch`` where early
  stopping kept an earlier epoch; ``extra``: a trainer's own final figures for the metrics.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from tqdm.auto import tqdm

from rl import keys
from rl.critics.config import CriticConfig


class Loop:
    """Epoch bookkeeping: history, tqdm bar, logger, optimiser-step timing."""

    def __init__(self, cfg: CriticConfig, progress: bool, logger: Any | None) -> None:
        self.bar = tqdm(total=cfg.total_epochs(), desc=f"critic[{cfg.name}]", disable=not progress, leave=False)
        self.logger = logger
        self.history: list[dict[str, Any]] = []
        self.step_time = 0.0
        self.samples = 0
        self.best_epoch: int | None = None  # set by early stopping: the epoch whose weights are kept
        self.extra: dict[str, Any] = {}  # a trainer's own figures, added to the metrics last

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


def optimiser(params: Any, lr: float, weight_decay: float) -> torch.optim.Optimizer:
    return torch.optim.AdamW(params, lr=lr, weight_decay=weight_decay)


def step(opt: torch.optim.Optimizer, loss: torch.Tensor, params: list[torch.nn.Parameter], clip: float) -> None:
    opt.zero_grad(set_to_none=True)
    loss.backward()
    if clip > 0:
        torch.nn.utils.clip_grad_norm_(params, clip)
    opt.step()


def batches(n: int, batch_size: int, generator: torch.Generator, device: torch.device) -> list[torch.Tensor]:
    return list(torch.randperm(n, generator=generator).to(device).split(batch_size))


def success(td: TensorDictBase) -> torch.Tensor | None:
    """The rows' episode ``success`` column, ``None`` where the data has none."""
    return td.get(keys.SUCCESS).reshape(-1) if keys.SUCCESS in td.keys() else None
