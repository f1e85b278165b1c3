"""A critic that scores at random: reranking with it is the random-of-N baseline arm."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from rl.policies.noise import RowNoise, row_seeds


class RandomCritic:
    """``mean ~ U(0, 1)`` i.i.d. per candidate, ``std = 0``; picking its argmax is a uniform pick."""

    def __init__(self, seed: int = 0):
        self.generator = torch.Generator().manual_seed(seed)
        self.state_dim = None

    def score(self, obs: TensorDictBase, chunks: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        # per row from the observation's noise seeds when it has them (rl.policies.noise)
        mean = RowNoise(chunks.shape[0], row_seeds(obs), self.generator).rand(chunks.shape[1])
        return mean, torch.zeros_like(mean)


def random_scorer(base: object, seed: int) -> RandomCritic:
    """The ``random`` critic (:mod:`rerank.parts`): a uniform scorer seeded by ``seed`` (``base`` unused)."""
    return RandomCritic(seed)
