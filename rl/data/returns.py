"""Discounted returns over an episode's step rewards."""

from __future__ import annotations

import torch


def discounted_return_to_go(rewards: torch.Tensor, gamma: float) -> torch.Tensor:
    """``G_t = sum_{j >= t} gamma^(j - t) r_j`` for a 1-D reward sequence, by the backward recursion
    ``G_t = r_t + gamma G_{t+1}``, ``G_T = 0`` (float64 accumulation)."""
    if rewards.dim() != 1:
        raise ValueError(f"rewards must be 1-D [T], got shape {tuple(rewards.shape)}")
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma must be in [0, 1], got {gamma}")
    r = rewards.to(torch.float64)
    out = torch.empty_like(r)
    acc = 0.0
    for t in range(r.shape[0] - 1, -1, -1):
        acc = float(r[t]) + gamma * acc
        out[t] = acc
    return out.to(rewards.dtype if rewards.is_floating_point() else torch.float32)


def discounted_window_sum(rewards: torch.Tensor, start: int, length: int, gamma: float) -> float:
    """``sum_{j < length} gamma^j r_{start + j}`` (the reward collected over one executed chunk)."""
    window = rewards[start : start + length].to(torch.float64)
    disc = gamma ** torch.arange(window.shape[0], dtype=torch.float64)
    return float((window * disc).sum())
