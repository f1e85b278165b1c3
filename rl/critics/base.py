"""The critic interface shared by every variant."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import torch
from tensordict import TensorDictBase


@runtime_checkable
class Critic(Protocol):
    """Scores candidate chunks: ``Q(s, chunk)``.

    ``score(obs, chunks)`` takes observations of batch ``[B]`` (keys of :mod:`rl.keys`) and
    candidate chunks ``[B, n, T, D]`` and returns ``(mean, std)``, both ``[B, n]`` float32:
    the predicted discounted return of executing each chunk from that state and then following
    the data's policy. ``std`` is the spread across an ensemble, zero where there is none.
    """

    def score(self, obs: TensorDictBase, chunks: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]: ...
