"""Behaviour cloning of a :class:`~rl.policies.flow.policy.FlowChunkPolicy` on decision rows."""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import nn
from tqdm import tqdm

from rl.device import resolve_device
from rl.keys import CHUNK, POSE, POSE_DIM, STATE
from rl.policies.flow.chunks import positions_to_delta
from rl.policies.flow.config import FlowConfig
from rl.policies.flow.policy import FlowChunkPolicy, sample_time
from rl.policies.normalize import Standardizer


def _decision_tensors(td: TensorDictBase, name: str) -> tuple[torch.Tensor, torch.Tensor | None, torch.Tensor]:
    """``(state [N, S], pose [N, 16] | None, chunk [N, T, D])`` from decision-level rows."""
    if not isinstance(td, TensorDictBase):
        raise TypeError(f"{name} must be a TensorDict of decision rows, got {type(td).__name__}")
    if td.batch_dims != 1 or td.batch_size[0] < 1:
        raise ValueError(f"{name} must have batch size [N] with N >= 1, got {list(td.batch_size)}")
    keys = td.keys(include_nested=True)
    missing = [k for k in (STATE, CHUNK) if k not in keys]
    if missing:
        raise ValueError(f"{name} lacks {missing}; decision rows need {STATE} [S] and {CHUNK!r} [T, D]")
    state = td.get(STATE).float().cpu()
    chunk = td.get(CHUNK).float().cpu()
    if state.ndim != 2 or chunk.ndim != 3:
        raise ValueError(
            f"{name}: expected {STATE} [N, S] and {CHUNK!r} [N, T, D], got {tuple(state.shape)} and {tuple(chunk.shape)}"
        )
    pose = td.get(POSE).float().cpu() if POSE in keys else None
    if pose is not None and pose.shape != (state.shape[0], POSE_DIM):
        raise ValueError(f"{name}: {POSE} must be [N, {POSE_DIM}], got {tuple(pose.shape)}")
    for key, x in ((STATE, state), (POSE, pose), (CHUNK, chunk)):
        if x is not None and not torch.isfinite(x).all():
            raise ValueError(f"{name}: {key} holds NaN or inf; drop those rows before training")
    return state, pose, chunk


def train_flow(
    cfg: FlowConfig | Mapping[str, Any],
    train_td: TensorDictBase,
    val_td: TensorDictBase | None = None,
    *,
    progress: bool = True,
    task: str = "",
) -> tuple[FlowChunkPolicy, dict[str, Any]]:
    """Fit a :class:`FlowChunkPolicy` on decision-level rows.

    ``train_td`` (and ``val_td``) have batch size ``[N]`` and hold ``("observation",
    "state")`` ``[S]``, ``"chunk"`` ``[T, D]`` and, optionally, ``("observation", "pose")``
    ``[16]`` (used as an input when present in ``train_td``). Normalisation statistics are fitted
    on ``train_td`` only. AdamW on mini-batches of ``cfg.batch_size`` for ``cfg.epochs`` passes.

    The validation loss uses one fixed draw of ``(x0, t)`` per validation row (seeded by
    ``cfg.seed``), so its curve over epochs is not blurred by fresh noise.

    Returns ``(policy, metrics)`` with ``metrics``: ``train_loss`` and ``val_loss`` (per-epoch
    lists; ``val_loss`` empty without ``val_td``), ``initial_val_loss`` (before the first step,
    or ``None``), ``steps``, ``seconds``, ``num_train``, ``num_val``.
    """
    if not isinstance(cfg, FlowConfig):
        cfg = FlowConfig.from_mapping(cfg)
    cfg.validate()
    device = resolve_device(cfg.device)
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)

    state, pose, chunk = _decision_tensors(train_td, "train_td")
    has_pose = pose is not None
    n_rows, chunk_len, action_dim = chunk.shape
    if cfg.target_frame == "delta" and not (has_pose and action_dim == POSE_DIM):
        raise ValueError(
            "target_frame='delta' needs pose chunks (action_dim=16) and ('observation', 'pose') in train_td, got "
            f"action_dim={action_dim}, has_pose={has_pose}; use target_frame='absolute'"
        )
    feats = torch.cat([state, pose], -1) if has_pose else state
    raw_target = positions_to_delta(chunk, pose, -1.0) if cfg.target_frame == "delta" else chunk  # type: ignore[arg-type]
    policy = FlowChunkPolicy(
        cfg,
        state_dim=state.shape[1],
        chunk_len=chunk_len,
        action_dim=action_dim,
        has_pose=has_pose,
        task=task,
        obs_norm=Standardizer.fit(feats),
        chunk_norm=Standardizer.fit(raw_target.reshape(n_rows, -1)),
    ).to(device)
    x_train = policy._features(state.to(device), None if pose is None else pose.to(device))
    y_train = policy.chunk_to_target(chunk.to(device), None if pose is None else pose.to(device))

    val = None
    if val_td is not None:
        v_state, v_pose, v_chunk = _decision_tensors(val_td, "val_td")
        if v_state.shape[1] != state.shape[1] or v_chunk.shape[1:] != chunk.shape[1:]:
            raise ValueError(
                f"val_td layout (state {v_state.shape[1]}, chunk {tuple(v_chunk.shape[1:])}) differs from train_td "
                f"(state {state.shape[1]}, chunk {tuple(chunk.shape[1:])})"
            )
        if has_pose and v_pose is None:
            raise ValueError(f"train_td has {POSE} but val_td does not")
        v_pose_d = None if v_pose is None else v_pose.to(device)
        vx = policy._features(v_state.to(device), v_pose_d)
        vy = policy.chunk_to_target(v_chunk.to(device), v_pose_d)
        vgen = torch.Generator().manual_seed(cfg.seed + 1)
        v_x0 = torch.randn(vy.shape, generator=vgen).to(device)
        v_t = sample_time(vy.shape[0], cfg.time_sampling, torch.device("cpu"), vgen).to(device)
        val = (vx, vy, v_x0, v_t)

    def val_loss() -> float:
        assert val is not None
        policy.eval()
        with torch.no_grad():
            losses = [
                policy.flow_loss(val[0][i : i + 4096], val[1][i : i + 4096], val[2][i : i + 4096], val[3][i : i + 4096])
                * min(4096, val[1].shape[0] - i)
                for i in range(0, val[1].shape[0], 4096)
            ]
        policy.train()
        return float(sum(losses) / val[1].shape[0])

    opt = torch.optim.AdamW(policy.net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    batch = min(cfg.batch_size, n_rows)
    steps_per_epoch = math.ceil(n_rows / batch)
    metrics: dict[str, Any] = {
        "train_loss": [],
        "val_loss": [],
        "initial_val_loss": val_loss() if val is not None else None,
        "steps": 0,
        "num_train": n_rows,
        "num_val": 0 if val is None else val[1].shape[0],
    }
    start = time.perf_counter()
    running = None
    bar = tqdm(total=cfg.epochs * steps_per_epoch, desc="train flow", disable=not progress, dynamic_ncols=True)
    policy.train()
    for epoch in range(cfg.epochs):
        perm = torch.randperm(n_rows, generator=gen).to(device)
        total = 0.0
        for i in range(steps_per_epoch):
            idx = perm[i * batch : (i + 1) * batch]
            loss = policy.flow_loss(x_train[idx], y_train[idx])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.grad_clip > 0:
                nn.utils.clip_grad_norm_(policy.net.parameters(), cfg.grad_clip)
            opt.step()
            value = loss.item()
            total += value * idx.shape[0]
            running = value if running is None else 0.98 * running + 0.02 * value
            metrics["steps"] += 1
            bar.update(1)
            bar.set_postfix(epoch=epoch + 1, loss=f"{running:.4f}", refresh=False)
        metrics["train_loss"].append(total / n_rows)
        if val is not None:
            metrics["val_loss"].append(val_loss())
            bar.set_postfix(epoch=epoch + 1, loss=f"{running:.4f}", val=f"{metrics['val_loss'][-1]:.4f}")
    bar.close()
    metrics["seconds"] = time.perf_counter() - start
    return policy.eval(), metrics
