"""CQL(H) for a critic of latent plans ``Q(s, z)``, written out top to bottom.

Not torchrl's ``CQLLoss``: it needs a SAC-style stochastic actor (the backup's next action and half of its logsumexp samples are drawn from that actor and weighted by their log-probs, and it trains the actor and an entropy alpha), whereas this critic has no actor: it evaluates the data's plans (z' = the next decision's encoded plan) and discounts each row by its own gamma**k.

For two Q nets ``Q_1, Q_2`` (target copies ``Q'_1, Q'_2``) and a minibatch of decisions
``(s, z, r_k, k, done_k, s', z')``:

1. Backup with the min of the two target nets, per-decision discount::

       y = r_k + gamma^k (1 - done_k) min_j Q'_j(s', z')

2. TD error of each net: ``L_TD,j = 1/2 E[(Q_j(s, z) - y)^2]``.

3. The CQL(H) regulariser pushes down a soft maximum of Q over *all* plans and pushes up Q on the
   data's plans. The soft maximum is estimated on the sample set ``{z, z_1, ..., z_M}``: the
   data's plan and ``M`` negatives ``z_i ~ U([-1, 1]^L)`` (the uniform density is a constant and
   drops out)::

       R_j = E[ T logsumexp(Q_j(s, z) / T, Q_j(s, z_1) / T, ..., Q_j(s, z_M) / T) - Q_j(s, z) ]  >= 0

   Why the data's plan is in the set: with the ``M`` negatives alone the gradient on the
   negatives' values sums to ``alpha`` however low they already are, so a 4-sample estimate
   pushes them to minus infinity and, through the shared network, drags the in-distribution
   values along (measured on the synthetic reach data: the gap ``E Q(z_i) - E Q(z)`` fell past
   -240 in 30 epochs while the TD error grew without bound). With ``z`` in the set the
   regulariser is ``>= 0`` and its gradient vanishes once the negatives sit well below the data,
   which is the conservatism CQL asks for, and no more.

4. ``L = sum_j (L_TD,j + alpha R_j)`` with ``alpha`` = the conservative weight (1.0).

Target nets follow ``theta' <- (1 - tau) theta' + tau theta`` after every step (tau = 0.005).
"""

from __future__ import annotations

import torch


def td_target(
    reward_k: torch.Tensor,
    discount: torch.Tensor,
    done_k: torch.Tensor,
    next_q_target: torch.Tensor,
) -> torch.Tensor:
    """``y = r_k + gamma^k (1 - done_k) min_j Q'_j(s', z')``; ``next_q_target`` is ``[2, B]``, ``discount`` is ``gamma^k``."""
    return reward_k + discount * (~done_k).float() * next_q_target.min(dim=0).values


def cql_h_loss(
    q_data: torch.Tensor,
    q_random: torch.Tensor,
    target: torch.Tensor,
    *,
    cql_weight: float,
    temperature: float = 1.0,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The loss of step 4 for ``q_data [J, B]`` (on the data's plans), ``q_random [J, B, M]`` and ``y [B]``.

    Returns the scalar loss and detached diagnostics (TD error, regulariser, the mean gap
    ``E Q(s, z_random) - E Q(s, z_data)``, negative when the critic is conservative).
    """
    td = 0.5 * (q_data - target.detach()).square().mean(-1)  # [J]
    q_set = torch.cat([q_data.unsqueeze(-1), q_random], dim=-1)  # [J, B, 1 + M]
    soft_max = temperature * torch.logsumexp(q_set / temperature, dim=-1)  # [J, B]
    regulariser = (soft_max - q_data).mean(-1)  # [J]
    loss = (td + cql_weight * regulariser).sum()
    info = {
        "td": td.mean().detach(),
        "cql_regulariser": regulariser.mean().detach(),
        "q_gap": (q_random.mean() - q_data.mean()).detach(),
        "q_data": q_data.mean().detach(),
    }
    return loss, info


@torch.no_grad()
def polyak_update(target: torch.nn.Module, online: torch.nn.Module, tau: float) -> None:
    """``theta' <- (1 - tau) theta' + tau theta`` for every parameter."""
    for p_target, p in zip(target.parameters(), online.parameters()):
        p_target.lerp_(p, tau)
