"""Plan VAE after TACO-RL / LMP: a latent space of chunks ("plans"), conditioned on the state.

Three networks over the standardised observation ``o`` and chunk features ``x``:

* posterior ``q(u | o, x) = N(mu_q, diag sigma_q^2)``,
* state-conditioned prior ``p(u | o) = N(mu_p, diag sigma_p^2)``,
* decoder ``p(x | o, z) = N(g(o, z), I)`` (unit variance in the standardised feature space).

**Squashing.** The plan is ``z = tanh(u)`` in ``(-1, 1)^L`` (L = 16): sample the Gaussian
pre-activation with the reparameterisation ``u = mu + sigma * eps``, then squash. The density of
``z`` follows by change of variables, ``log q(z) = log N(u; mu, sigma) - sum_j log(1 - tanh(u_j)^2)``;
because the *same* bijection maps both posterior and prior, the KL between the squashed
distributions equals the KL between the Gaussians, ``KL(q_z || p_z) = KL(q_u || p_u)``, which is
computed in closed form. The deterministic plan of a chunk is ``tanh(mu_q)``: the squashed
posterior mean of ``u``, which is the median (not the mean) of each ``z_j`` since tanh is monotone.

**Loss** (beta = 1e-3, KL balancing with alpha = 0.8 as in DreamerV2 / TACO-RL appendix D.1)::

    L = 1/2 ||x - g(o, z)||^2 + beta * [alpha KL(sg(q) || p) + (1 - alpha) KL(q || sg(p))]

``sg`` is stop-gradient: the prior is pulled towards the posterior four times harder than the
posterior towards the prior, so plans are not regularised towards a poorly trained prior.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from rl.critics.networks import grouped_first_layer, mlp

LOG_STD_MIN = -5.0
LOG_STD_MAX = 2.0


def gaussian_kl(mu_q: torch.Tensor, log_std_q: torch.Tensor, mu_p: torch.Tensor, log_std_p: torch.Tensor) -> torch.Tensor:
    """``KL(N(mu_q, s_q^2) || N(mu_p, s_p^2))`` summed over the last (diagonal) dimension.

    Per dimension: ``log(s_p / s_q) + (s_q^2 + (mu_q - mu_p)^2) / (2 s_p^2) - 1/2``.
    """
    var_q = (2 * log_std_q).exp()
    var_p = (2 * log_std_p).exp()
    kl = log_std_p - log_std_q + (var_q + (mu_q - mu_p).square()) / (2 * var_p) - 0.5
    return kl.sum(-1)


class PlanVAE(nn.Module):
    """Posterior, prior and decoder of the latent plan space (see the module docstring)."""

    def __init__(self, obs_dim: int, chunk_dim: int, latent_dim: int, hidden_sizes: Sequence[int]) -> None:
        super().__init__()
        self.latent_dim = latent_dim
        self.posterior = mlp(obs_dim + chunk_dim, hidden_sizes, 2 * latent_dim)
        self.prior = mlp(obs_dim, hidden_sizes, 2 * latent_dim)
        self.decoder = mlp(obs_dim + latent_dim, hidden_sizes, chunk_dim)
        self.obs_dim = obs_dim
        self._packed: tuple[tuple, list[tuple[torch.Tensor, torch.Tensor]]] | None = None

    @staticmethod
    def _split(out: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mu, log_std = out.chunk(2, dim=-1)
        return mu, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def posterior_params(self, obs: torch.Tensor, chunk: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(mu_q, log sigma_q)`` of ``u``, ``[..., L]`` each."""
        return self._split(self.posterior(torch.cat([obs, chunk], dim=-1)))

    def prior_params(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(mu_p, log sigma_p)`` of ``u``, ``[..., L]`` each."""
        return self._split(self.prior(obs))

    def decode(self, obs: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """Mean chunk features ``g(o, z)``."""
        return self.decoder(torch.cat([obs, z], dim=-1))

    def encode_mean(self, obs: torch.Tensor, chunk: torch.Tensor) -> torch.Tensor:
        """The deterministic plan of a chunk, ``tanh(mu_q)``."""
        return torch.tanh(self.posterior_params(obs, chunk)[0])

    def encode_mean_grouped(self, obs: torch.Tensor, chunk: torch.Tensor) -> torch.Tensor:
        """``encode_mean`` of ``n`` chunks per state without autograd: ``obs [B, O]``,
        ``chunk [B, n, C]`` -> plans ``[B, n, L]``.

        Equal, up to float rounding, to ``encode_mean(obs repeated n times, chunk)``: the state's
        share of the first layer, ``W_o o + b``, is computed once per state, only the ``mu``
        half of the last layer is evaluated, and the products run on cached contiguous
        transposed weights (see :meth:`_packed_posterior`).
        """
        if torch.is_grad_enabled():
            raise RuntimeError("PlanVAE.encode_mean_grouped is for scoring; call it under torch.no_grad()")
        b, n, _ = chunk.shape
        (w_obs, w_chunk, b_first), layers, (w_mu, b_mu) = self._packed_posterior()
        shared = torch.addmm(b_first, obs, w_obs)  # [B, h]
        h = grouped_first_layer(shared, chunk, w_chunk).relu_()
        for w_t, bias in layers:
            h = torch.addmm(bias, h, w_t).relu_()
        return torch.addmm(b_mu, h, w_mu).tanh_().view(b, n, self.latent_dim)

    def _packed_posterior(self):
        """The posterior MLP's weights as ``[in, out]`` contiguous copies (``addmm`` on a
        transposed view is about half as fast at sampling's row counts): the first layer split
        into its state and chunk columns, the last restricted to the ``mu`` outputs. Cached, keyed
        on every parameter's storage and version, so optimiser steps and ``load_state_dict``
        refresh it."""
        linears = [m for m in self.posterior if isinstance(m, nn.Linear)]
        key = tuple((p.data_ptr(), p._version) for lin in linears for p in (lin.weight, lin.bias))
        if self._packed is None or self._packed[0] != key:
            first, last, o, lat = linears[0], linears[-1], self.obs_dim, self.latent_dim
            packed = (
                (first.weight[:, :o].t().contiguous(), first.weight[:, o:].t().contiguous(), first.bias.detach().clone()),
                [(lin.weight.t().contiguous(), lin.bias.detach().clone()) for lin in linears[1:-1]],
                (last.weight[:lat].t().contiguous(), last.bias[:lat].clone()),
            )
            self._packed = (key, packed)
        return self._packed[1]

    def sample_prior(self, obs: torch.Tensor, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """``n`` squashed plans per state from the prior: ``[B, O] -> [B, n, L]``."""
        mu, log_std = self.prior_params(obs)
        eps = torch.randn((obs.shape[0], n, self.latent_dim), generator=generator, device=obs.device, dtype=obs.dtype)
        return torch.tanh(mu.unsqueeze(1) + log_std.exp().unsqueeze(1) * eps)

    def loss(
        self,
        obs: torch.Tensor,
        chunk: torch.Tensor,
        *,
        kl_weight: float,
        kl_balance: float,
        sample: bool = True,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Balanced negative ELBO of a minibatch; ``sample=False`` decodes the posterior mean (validation)."""
        mu_q, ls_q = self.posterior_params(obs, chunk)
        mu_p, ls_p = self.prior_params(obs)
        u = mu_q + ls_q.exp() * torch.randn_like(mu_q) if sample else mu_q
        recon = 0.5 * (self.decode(obs, torch.tanh(u)) - chunk).square().sum(-1).mean()
        kl_prior = gaussian_kl(mu_q.detach(), ls_q.detach(), mu_p, ls_p).mean()
        kl_post = gaussian_kl(mu_q, ls_q, mu_p.detach(), ls_p.detach()).mean()
        kl = kl_balance * kl_prior + (1.0 - kl_balance) * kl_post
        loss = recon + kl_weight * kl
        return loss, {"recon": recon.detach(), "kl": kl_prior.detach()}
