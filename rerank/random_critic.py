"""A critic that scores at random: reranking with it is the random-of-N baseline arm."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase


class RandomCritic:
    """``mean ~ U(0, 1)`` i.i.d. per candidate, ``std = 0``; picking its argmax is a uniform pick."""

    def __init__(self, seed: int = 0):
        self.generator = torch.Generator().manual_seed(seed)
        self.state_dim = None

    def score(self, obs: TensorDictBase, chunks: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean = torch.rand(chunks.shape[:2], generator=self.generator)
        return mean, torch.zeros_like(mean)
