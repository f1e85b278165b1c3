"""Draw the N candidate chunks a reranker scores: from the base policy, or from a critic's prior."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase


class CandidateSampler:
    """``proposal="base"``: ``base.sample(obs, n)`` in one batched call.
    ``proposal="prior"``: ``critic.propose(obs, n)`` (latent-plan critics decode plans from their
    state-conditioned prior)."""

    def __init__(self, base, critic=None, proposal: str = "base"):
        if proposal not in ("base", "prior"):
            raise ValueError(f"proposal must be 'base' or 'prior', got {proposal!r}")
        if proposal == "prior" and not hasattr(critic, "propose"):
            raise ValueError(
                f"proposal='prior' needs a critic with propose(obs, n) (the latent-plan critic); got {type(critic).__name__}"
            )
        self.base, self.critic, self.proposal = base, critic, proposal

    def __call__(self, obs: TensorDictBase, n: int) -> torch.Tensor:
        if self.proposal == "prior":
            return self.critic.propose(obs, n)
        return self.base.sample(obs, n)
