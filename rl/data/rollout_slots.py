"""A batched rollout's per-slot bookkeeping (:class:`rl.data.rollout.RolloutRunner`): which episode
each slot runs, where it is in its episode and its chunk, its decision rows so far, and the
circular step buffers its step rows are cut out of when its episode ends.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Generic, TypeVar

import numpy as np
import torch

Spec = TypeVar("Spec")


@dataclass
class Slots(Generic[Spec]):
    """What a rollout keeps per slot, and the circular step buffers ``[ring, B, ...]``: a step is recorded
    batch-wide (one copy per key), an episode's rows cut out when it ends (per-slot TensorDict
    indexing on every step cost more than the physics). ``Spec``: what a slot runs (the rollout's
    :class:`~rl.data.rollout.EpisodeSpec`), kept as it is."""

    queue: Iterator[Spec]
    ring: int  # rows per buffer: more than an episode's steps
    spec: list[Spec | None]  # None: no episode in flight
    decisions: list[list[dict]]
    t: np.ndarray  # step of the slot's episode
    g0: np.ndarray  # global step index at which the slot's episode began
    digest: list[str]
    chunk_pos: np.ndarray  # the next step of the slot's chunk
    chunk: torch.Tensor | None = None  # [B, T, D] once the policy was first called
    buf: dict[str, torch.Tensor] = field(default_factory=dict)
    g: int = 0  # global step index

    @classmethod
    def of(cls, queue: Iterator[Spec], b: int, ring: int) -> Slots[Spec]:
        """``b`` slots with no episode yet."""
        return cls(
            queue,
            ring,
            [None] * b,
            [[] for _ in range(b)],
            np.zeros(b, dtype=np.int64),
            np.zeros(b, dtype=np.int64),
            [""] * b,
            np.zeros(b, dtype=np.int64),
        )

    def idle(self) -> bool:
        """No slot has an episode in flight."""
        return all(s is None for s in self.spec)

    def active(self) -> list[int]:
        """The slots with an episode in flight."""
        return [i for i in range(len(self.spec)) if self.spec[i] is not None]

    def record(self, name: str, value: torch.Tensor) -> None:
        """Step ``g``'s batch-wide ``value`` of column ``name``."""
        if name not in self.buf:
            self.buf[name] = torch.zeros(self.ring, *value.shape, dtype=value.dtype)
        self.buf[name][self.g % self.ring] = value

    def cut(self, i: int) -> dict[str, torch.Tensor]:
        """Slot ``i``'s rows of its episode so far, per column."""
        return {name: ring_rows(t, int(self.g0[i]), self.g, i) for name, t in self.buf.items()}


def ring_rows(ring: torch.Tensor, start: int, stop: int, slot: int) -> torch.Tensor:
    """Rows ``start .. stop - 1`` (global step indices, ``stop - start <= len(ring)``) of column
    ``slot`` of a circular buffer ``[R, B, ...]``, as a fresh contiguous tensor: one or two slices
    (a gather of ``arange(start, stop) % R`` cost more)."""
    r = ring.shape[0]
    a, n = start % r, stop - start
    fresh = torch.contiguous_format
    if a + n <= r:
        return ring[a : a + n, slot].clone(memory_format=fresh)  # a copy: the ring is overwritten later
    return torch.cat([ring[a:, slot], ring[: a + n - r, slot]])
