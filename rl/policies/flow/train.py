"""Behaviour cloning of a :class:`~rl.policies.flow.policy.FlowChunkPolicy` on decision rows.

Read top to bottom: resolve the chunk frame, fit the normalisers on the training rows, then
AdamW on the flow-matching loss for ``epochs`` passes, keeping an exponential moving average of
the weights (what Diffusion Policy samples with), and report the loss on held-out rows with one
fixed draw of ``(x_0, t)`` per row, so that its curve is not blurred by fresh noise.

Fine-tuning (``init``): start from a trained policy's weights *and its normalisers*, with the
config's training fields (``lr``, ``epochs``, ...) and the trained policy's architecture, frame and
sampling settings. The normalisers are kept, not refitted: refitting them on the new rows would
move every input and output of the trained network at once, so the first step of fine-tuning
would start from a different function than the policy being improved. Weighted behaviour cloning
(``weights``): each row's loss counts by its weight (normalised to mean 1 over the rows).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Mapping
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import nn
from torch.optim.swa_utils import AveragedModel
from tqdm import tqdm

from rl import keys
from rl.device import flush_denormals, resolve_device
from rl.envs.registry import TASKS
from rl.policies.features import task_frame as config_task_frame
from rl.policies.features import with_task_frame
from rl.policies.flow.config import FlowConfig
from rl.policies.flow.policy import FlowChunkPolicy
from rl.policies.layout import ObsLayout

#: what a fine-tuned policy keeps of the policy it starts from: the network's shape, the chunk's
#: frame (its normalisers are fitted in it), how it samples, and the flow times it was trained on
#: (another time distribution is another objective); the other fields of the config (lr, epochs,
#: batch_size, weight_decay, grad_clip, ema, seed, device) train it
INHERITED_FIELDS = (
    "hidden",
    "blocks",
    "time_dim",
    "prediction",
    "chunk_frame",
    "object_block",
    "num_steps",
    "temperature",
    "time_sampling",
)


def sample_time(m: int, kind: str, generator: torch.Generator | None = None) -> torch.Tensor:
    """``m`` flow times: ``U(0, 1)`` or ``sigmoid(N(0, 1))`` (``"logit_normal"``)."""
    if kind == "uniform":
        return torch.rand(m, generator=generator)
    return torch.sigmoid(torch.randn(m, generator=generator))


def _check_rows(td: TensorDictBase, name: str) -> None:
    if not isinstance(td, TensorDictBase) or td.batch_dims != 1 or td.batch_size[0] < 1:
        raise ValueError(f"{name} must be a TensorDict of decision rows with batch size [N], N >= 1")
    missing = [k for k in (keys.STATE, keys.CHUNK) if k not in td.keys(include_nested=True)]
    if missing:
        raise ValueError(f"{name} lacks {missing}; decision rows need {keys.STATE} [S] and {keys.CHUNK!r} [T, D]")
    for key in (keys.STATE, keys.POSE, keys.CHUNK):
        if key in td.keys(include_nested=True) and not torch.isfinite(td.get(key)).all():
            raise ValueError(f"{name}: {key} holds NaN or inf; drop those rows before training")


def _check_weights(weights: torch.Tensor | None, rows: int, name: str) -> torch.Tensor | None:
    """``weights`` as float32 ``[rows]`` normalised to mean 1; ``ValueError`` for a wrong shape,
    a negative or non-finite weight, or all zero."""
    if weights is None:
        return None
    w = torch.as_tensor(weights, dtype=torch.float32).reshape(-1)
    if w.shape[0] != rows:
        raise ValueError(f"{name} has {w.shape[0]} entries for {rows} rows")
    if not torch.isfinite(w).all() or bool((w < 0).any()) or not float(w.sum()) > 0:
        raise ValueError(f"{name} must be finite, >= 0 and not all zero")
    return w / w.mean()


def fine_tune_config(init: FlowConfig, cfg: FlowConfig) -> FlowConfig:
    """``cfg``'s training fields over ``init``'s :data:`INHERITED_FIELDS`."""
    return dataclasses.replace(cfg, **{f: getattr(init, f) for f in INHERITED_FIELDS})


def train_flow(
    cfg: FlowConfig | Mapping[str, Any],
    train_td: TensorDictBase,
    val_td: TensorDictBase | None = None,
    *,
    progress: bool = True,
    task: str = "",
    task_frame: Mapping[str, Any] | None = None,
    init: FlowChunkPolicy | None = None,
    weights: torch.Tensor | None = None,
    val_weights: torch.Tensor | None = None,
) -> tuple[FlowChunkPolicy, dict[str, Any]]:
    """Fit a flow policy on decision rows (``("observation", ...)`` and ``"chunk"`` ``[T, D]``).

    A ``chunk_frame`` left ``None`` is the task's (``task_frame``, else ``configs/task/<task>.yaml``).
    ``init``: fine-tune this trained policy (its weights, normalisers and :data:`INHERITED_FIELDS`;
    it is not modified) instead of training a new one; the rows must have its layout.
    ``weights`` / ``val_weights`` ``[N]``: per-row weights of the training / held-out loss
    (weighted behaviour cloning), normalised to mean 1.
    Returns ``(policy in eval mode, metrics)``; metrics: per-epoch ``train_loss`` and ``val_loss``
    (empty without ``val_td``), ``initial_val_loss``, ``steps``, ``seconds``, ``num_train``,
    ``num_val``, ``config`` (as resolved), ``fine_tuned`` (whether it started from ``init``).
    """
    with flush_denormals():  # tiny gradients slow CPU steps many-fold (rl.device.flush_denormals)
        return _train_flow(
            cfg,
            train_td,
            val_td,
            progress=progress,
            task=task,
            task_frame=task_frame,
            init=init,
            weights=weights,
            val_weights=val_weights,
        )


def _train_flow(
    cfg, train_td, val_td, *, progress, task, task_frame, init, weights, val_weights
) -> tuple[FlowChunkPolicy, dict[str, Any]]:
    cfg = FlowConfig.of(cfg)  # the flow's own fields (a FlowPolicyConfig's name and checkpoint are the policy group's)
    if init is not None:
        cfg = fine_tune_config(init.cfg, cfg)
    else:
        cfg = with_task_frame(cfg, task_frame if task_frame is not None else config_task_frame(task))
    _check_rows(train_td, "train_td")
    device = resolve_device(cfg.device)
    names = [f"{n}[{i}]" for n, size in TASKS[task].state_layout for i in range(size)] if task in TASKS else None
    policy, gen = _initial_policy(
        cfg, ObsLayout.from_decisions(train_td, task=task or "unknown", state_names=names), train_td, init
    )
    policy.to(device)
    x_train, y_train = (t.to(device) for t in policy.features.decision_features(train_td.to(device)))
    w_train = _check_weights(weights, x_train.shape[0], "weights")
    w_train = None if w_train is None else w_train.to(device)
    val = _held_out(policy, val_td, names, cfg, device, val_weights)
    ema = AveragedModel(policy.net, avg_fn=functools.partial(_ema_avg, ema=cfg.ema)) if cfg.ema > 0 else None

    opt = torch.optim.AdamW(policy.net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    n_rows = x_train.shape[0]
    batch = min(cfg.batch_size, n_rows)
    steps_per_epoch = math.ceil(n_rows / batch)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.epochs * steps_per_epoch)
    metrics: dict[str, Any] = {
        "train_loss": [],
        "val_loss": [],
        "initial_val_loss": _val_loss(policy, ema, val) if val else None,
        "steps": 0,
        "num_train": n_rows,
        "num_val": 0 if val is None else val[1].shape[0],
    }
    start = time.perf_counter()
    bar = tqdm(total=cfg.epochs * steps_per_epoch, desc="train flow", disable=not progress, dynamic_ncols=True)
    policy.train()
    for epoch in range(cfg.epochs):
        perm = torch.randperm(n_rows, generator=gen).to(device)
        total = 0.0
        for i in range(steps_per_epoch):
            idx = perm[i * batch : (i + 1) * batch]
            total += _step(
                policy, opt, sched, ema, cfg, gen, x_train[idx], y_train[idx], None if w_train is None else w_train[idx]
            )
            metrics["steps"] += 1
            bar.update(1)
        metrics["train_loss"].append(total / n_rows)
        if val is not None:
            metrics["val_loss"].append(_val_loss(policy, ema, val))
            bar.set_postfix(epoch=epoch + 1, loss=f"{metrics['train_loss'][-1]:.4f}", val=f"{metrics['val_loss'][-1]:.4f}")
    bar.close()
    if ema is not None:
        policy.net.load_state_dict(ema.module.state_dict())
    metrics["seconds"] = time.perf_counter() - start
    metrics["config"] = {k: v for k, v in vars(cfg).items()}
    metrics["fine_tuned"] = init is not None
    return policy.eval(), metrics


def _initial_policy(
    cfg: FlowConfig, layout: ObsLayout, train_td: TensorDictBase, init: FlowChunkPolicy | None
) -> tuple[FlowChunkPolicy, torch.Generator]:
    """The policy to train, seeded (``cfg.seed``: its initial weights, then the training draws'
    generator): ``init``'s weights and normalisers, or new weights with normalisers fitted on the rows."""
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    if init is not None:
        init.layout.check(layout, what="the policy to fine-tune (init)")
        policy = FlowChunkPolicy(cfg, init.layout)
        policy.load_state_dict({k: v.detach().cpu() for k, v in init.state_dict().items()})  # normalisers included
    else:
        policy = FlowChunkPolicy(cfg, layout)
        policy.features.fit(train_td.to("cpu"))
    return policy, gen


def _held_out(
    policy: FlowChunkPolicy,
    val_td: TensorDictBase | None,
    names: list[str] | None,
    cfg: FlowConfig,
    device: torch.device,
    val_weights: torch.Tensor | None,
) -> tuple[torch.Tensor, ...] | None:
    """The held-out rows as ``(features, targets, x_0, t[, weights])``, with one fixed draw of
    ``(x_0, t)`` per row (seed ``cfg.seed + 1``) so the loss curve is not blurred by fresh noise;
    ``None`` without held-out rows."""
    if val_td is None or val_td.shape[0] == 0:
        return None
    _check_rows(val_td, "val_td")
    layout = policy.layout
    ObsLayout.from_decisions(val_td, task=layout.task, state_names=names).check(layout, what="val_td")
    vx, vy = policy.features.decision_features(val_td.to(device))
    vgen = torch.Generator().manual_seed(cfg.seed + 1)
    val = (vx, vy, torch.randn(vy.shape, generator=vgen).to(device), sample_time(vy.shape[0], cfg.time_sampling, vgen).to(device))
    w_val = _check_weights(val_weights, vy.shape[0], "val_weights")
    return val if w_val is None else (*val, w_val.to(device))


def _ema_avg(averaged: torch.Tensor, current: torch.Tensor, updates: torch.Tensor, *, ema: float) -> torch.Tensor:
    """EMA with warm-up: decay_k = min(ema, (1 + k) / (10 + k)) after k updates, so that a short run
    (a few hundred steps on a small dataset) averages over its own steps, not over its initial
    weights (with a fixed 0.999 a 700-step run kept most of its random start)."""
    decay = min(ema, (1.0 + float(updates)) / (10.0 + float(updates)))
    return averaged * decay + current * (1.0 - decay)


def _val_loss(policy: FlowChunkPolicy, ema: AveragedModel | None, val: tuple[torch.Tensor, ...]) -> float:
    """The held-out loss of the weights that will be sampled with (the EMA's, where there is one)."""
    net = policy.net
    if ema is not None:
        policy.net = ema.module
    try:
        with torch.no_grad():
            rows = val[1].shape[0]
            return float(
                sum(policy.flow_loss(*(v[i : i + 4096] for v in val)) * min(4096, rows - i) for i in range(0, rows, 4096)) / rows
            )
    finally:
        policy.net = net


def _step(
    policy: FlowChunkPolicy,
    opt: torch.optim.Optimizer,
    sched: torch.optim.lr_scheduler.LRScheduler,
    ema: AveragedModel | None,
    cfg: FlowConfig,
    gen: torch.Generator,
    x: torch.Tensor,
    y: torch.Tensor,
    w: torch.Tensor | None,
) -> float:
    """One optimiser step on a minibatch, its ``(x_0, t)`` drawn from ``gen``; returns the batch's summed loss."""
    x0 = torch.randn(x.shape[0], y.shape[1], generator=gen).to(x.device)
    t = sample_time(x.shape[0], cfg.time_sampling, gen).to(x.device)
    loss = policy.flow_loss(x, y, x0, t, w)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    if cfg.grad_clip > 0:
        nn.utils.clip_grad_norm_(policy.net.parameters(), cfg.grad_clip)
    opt.step()
    sched.step()
    if ema is not None:
        ema.update_parameters(policy.net)
    return loss.item() * x.shape[0]
