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
    # on Python floats (float64): a torch scalar op per step cost more than the recursion itself
    out = [0.0] * rewards.shape[0]
    acc = 0.0
    for t, r in zip(range(len(out) - 1, -1, -1), reversed(rewards.to(torch.float64).tolist())):
        acc = r + gamma * acc
        out[t] = acc
    return torch.tensor(out, dtype=torch.float64).to(rewards.dtype if rewards.is_floating_point() else torch.float32)


def discounted_window_sum(rewards: torch.Tensor, start: int, length: int, gamma: float) -> float:
    """``sum_{j < length} gamma^j r_{start + j}`` (the reward collected over one executed chunk)."""
    window = rewards[start : start + length].to(torch.float64)
    disc = gamma ** torch.arange(window.shape[0], dtype=torch.float64)
    return float((window * disc).sum())


def discounted_window_sums(rewards: torch.Tensor, starts: list[int], ends: list[int], gamma: float) -> list[float]:
    """``[discounted_window_sum(rewards, s, e - s, gamma) for s, e in zip(starts, ends)]``.

    Windows without a non-zero reward sum to exactly ``0.0`` without the arithmetic: with a sparse
    reward that is every window but the one where the task succeeded, and the per-window tensor
    ops cost more than the rest of an episode's decision rows.
    """
    hits = torch.nonzero(rewards != 0).flatten().tolist()  # NaN is != 0: it takes the full path
    return [
        discounted_window_sum(rewards, s, e - s, gamma) if any(s <= j < e for j in hits) else 0.0 for s, e in zip(starts, ends)
    ]
