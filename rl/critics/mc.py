"""Monte Carlo return critic: a vectorised ensemble of K MLPs regressing ``return_to_go``.

Each member ``k`` models ``Q_k(s, c) ~ G_t``, the discounted return observed after executing chunk
``c`` from state ``s`` and then following the data's policy, on the input
``x = [x_obs(s), x_chunk(c)]`` of :mod:`rl.policies.features`. The head is either

* ``mse``: ``Q_k = mu_G + sigma_G f_k(x)`` with ``f_k`` fit by squared error to the standardised
  return ``(G - mu_G) / sigma_G``, or
* ``hl_gauss``: ``Q_k = sum_i softmax(f_k(x))_i c_i``, ``f_k`` fit by the HL-Gauss cross-entropy on
  bins spanning the training returns (:mod:`rl.critics.losses`).

With ``bootstrap`` each member weights each row by its own ``w_{k,n} ~ Poisson(1)`` (the online
bootstrap), so the members see different resamplings of the data in one shared minibatch.

``target="advantage"`` splits each member into a state baseline and what the chunk adds::

    Q_k(s, c) = V_k(s) + sigma_G a_k(x),   V_k fit to G first (the head above, on x_obs(s) alone,
                                           early-stopped), then frozen;
                                           a_k fit by squared error to (G - V_k^other(s)) / sigma_G

Across states the return is dominated by where the state is; a member that must also predict
that can rank states well and still not know which of N near-identical chunks is better. ``a_k``
sees the same input but regresses only the residual, and ranking at one state reads it alone
(``V_k(s)`` is common to the candidates). The baseline is fit in a stage of its own: fit
jointly, it memorised the one return observed at each training state (each state is seen with
one chunk), leaving the chunk head nothing to explain (held-out R² 0.6 against 0.96 on the
tests' synthetic returns). Even fit apart, a baseline partly memorises its training states, so
each member has two baselines fit on alternate episodes (``episode % 2``) and a row's residual
is taken against the baseline that never saw its episode (cross-fitting); ``V_k`` at scoring is
the mean of the two. The residual head is squared error whatever ``loss``
says: HL-Gauss bins need the target's range before training, and the residual's range is known
only once the baseline is trained.

``score`` returns ``mean = (1/K) sum_k Q_k`` and ``std = sqrt((1/K) sum_k (Q_k - mean)^2)``, the
population spread of the members (exactly 0 when K = 1 or when all members agree).
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import torch
from tensordict import TensorDictBase

from rl import keys
from rl.critics.config import MCConfig
from rl.policies.layout import ObsLayout
from rl.critics.losses import HLGauss, squared_error, value_range
from rl.critics.networks import EnsembleMLP
from rl.normalize import Moments, RunningNormalizer
from rl.critics.offline import OfflineCritic


class MCCritic(OfflineCritic):
    """``Q(s, chunk)`` ensemble trained on Monte Carlo returns. Build it with :func:`rl.critics.train_critic`."""

    name = "mc"

    def __init__(self, cfg: MCConfig, layout: ObsLayout) -> None:
        super().__init__(cfg, layout)
        self.in_dim = self.features.obs_dim + self.features.chunk_dim
        head = 1 if cfg.loss == "mse" else cfg.num_bins
        #: the chunk head regresses the residual over a state baseline (MCConfig.target)
        self.advantage = getattr(cfg, "target", "return") == "advantage"
        self.ensemble = EnsembleMLP(cfg.ensemble_size, self.in_dim, cfg.hidden_sizes, 1 if self.advantage else head)
        if self.advantage:
            # two folds of K baselines: member f*K + k is fit on the episodes of fold f only
            self.baseline = EnsembleMLP(2 * cfg.ensemble_size, self.features.obs_dim, cfg.hidden_sizes, head)
        #: which part training fits (``"baseline"``, then ``"advantage"``; ``"all"`` otherwise): while
        #: the baseline is fit the chunk head is left out of the values, so its metrics are V's
        self.stage = "all"
        self.return_norm = RunningNormalizer(())
        self.hl_gauss = HLGauss(cfg.num_bins, sigma_ratio=cfg.hl_gauss_sigma) if cfg.loss == "hl_gauss" else None

    @property
    def ensemble_size(self) -> int:
        return self.ensemble.k

    # ------------------------------------------------------------------------------- statistics
    def fit_statistics(self, td: TensorDictBase) -> None:
        returns = td.get(keys.RETURN_TO_GO).float().reshape(-1)
        if not torch.isfinite(returns).all():
            raise ValueError("return_to_go contains NaN or inf")
        self.features.fit(td)
        self.return_norm.update(returns)
        if self.hl_gauss is not None:
            self.hl_gauss.set_range(*value_range(returns, self.cfg.value_margin))

    @torch.no_grad()
    def fit_statistics_stream(self, chunks: Iterable[TensorDictBase]) -> int:
        """:meth:`fit_statistics` over the rows of consecutive chunks, holding one chunk at a time;
        returns the rows seen. Each normaliser gets the float64 :class:`~rl.normalize.Moments` of all
        chunks merged (Chan's update), folded in once; the HL-Gauss support comes from the running
        minimum and maximum. One chunk gives exactly what :meth:`fit_statistics` gives; several agree
        to float64 rounding, below the float32 the normalisers store."""
        f = self.features
        obs_m = chunk_m = ret_m = None
        lo, hi = math.inf, -math.inf
        for td in chunks:
            returns = td.get(keys.RETURN_TO_GO).float().reshape(-1)
            if not torch.isfinite(returns).all():
                raise ValueError("return_to_go contains NaN or inf")
            if returns.numel() == 0:
                continue
            parts = (*self.feature_moments(td), Moments.of(returns, ()))
            obs_m, chunk_m, ret_m = (new if old is None else old.merge(new) for old, new in zip((obs_m, chunk_m, ret_m), parts))
            lo, hi = min(lo, float(returns.min())), max(hi, float(returns.max()))
        if ret_m is None:
            raise ValueError("fit_statistics_stream: no rows in the stream")
        f.obs_norm.update_moments(obs_m)
        f.chunk_norm.update_moments(chunk_m)
        self.return_norm.update_moments(ret_m)
        if self.hl_gauss is not None:
            # value_range of the extremes is value_range of all returns (it reads only min and max)
            self.hl_gauss.set_range(*value_range(torch.tensor([lo, hi]), self.cfg.value_margin))
        return ret_m.count

    def value_range(self) -> list[float] | None:
        return None if self.hl_gauss is None else [self.hl_gauss.v_min, self.hl_gauss.v_max]

    # ---------------------------------------------------------------------------------- forward
    def inputs(self, td: TensorDictBase) -> torch.Tensor:
        """Critic inputs ``[N, O + T*D]`` of decision rows (each row's own chunk)."""
        x_obs, x_chunk = self.features.decision_features(td)
        return torch.cat([x_obs, x_chunk], dim=-1)

    def parameters_to_train(self) -> list[torch.nn.Parameter]:
        """The weights the optimiser updates (the chunk ensemble and, for advantages, the baseline)."""
        if self.advantage and self.stage == "baseline":
            return list(self.baseline.parameters())
        return list(self.ensemble.parameters())

    def member_values(self, x: torch.Tensor) -> torch.Tensor:
        """Each member's predicted return, ``[N, in] -> [K, N]``."""
        values = self._chunk_values(self.ensemble(x))
        if self.advantage:
            values = values + self._state_values(x[:, : self.features.obs_dim])
        return values

    def _chunk_values(self, out: torch.Tensor) -> torch.Tensor:
        """The chunk ensemble's outputs ``[K, N, head]`` in return units ``[K, N]`` (advantages
        for ``target="advantage"``)."""
        if not self.advantage:
            return self._head_values(out)
        return out[..., 0] * (0.0 if self.stage == "baseline" else self.return_norm.std)

    def _state_values(self, x_obs: torch.Tensor) -> torch.Tensor:
        """``V_k(s) [K, N]``: member k's baseline, the mean of its two folds' (common to every candidate)."""
        folds = self._head_values(self.baseline(x_obs))  # [2K, N]
        return 0.5 * (folds[: self.ensemble_size] + folds[self.ensemble_size :])

    def _fold_mask(self, fold: torch.Tensor | None, n: int, device: torch.device) -> torch.Tensor:
        """``[2K, N]``: 1 where baseline member ``f*K + k`` may fit row ``i`` (``fold[i] == f``)."""
        if fold is None:
            raise ValueError("target='advantage' trains on rows with their episode's fold (loss(..., fold=...))")
        k = self.ensemble_size
        member_fold = torch.arange(2 * k, device=device) // k
        return (member_fold[:, None] == fold.to(device)[None, :]).float()

    def _head_values(self, out: torch.Tensor) -> torch.Tensor:
        """Ensemble outputs ``[K, N, head]`` to returns ``[K, N]``."""
        if self.hl_gauss is None:
            return self.return_norm.denormalize(out[..., 0])
        return self.hl_gauss.value(out)

    def loss(
        self, x: torch.Tensor, returns: torch.Tensor, weights: torch.Tensor | None = None, fold: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Training loss of a minibatch: mean over members of the (weighted) mean row loss.

        ``weights [K, N]`` are per-member row weights (bootstrap); ``None`` weights every row 1.
        ``fold [N]`` (0 or 1, by episode) is read by ``target="advantage"`` only: baseline
        member ``f*K + k`` fits the rows of fold ``f``, and a row's residual is taken against the
        baseline of the *other* fold (cross-fitting: a baseline never explains the return of a
        state it was fit on, which it would have memorised).
        """
        if self.advantage:
            k, n = self.ensemble_size, x.shape[0]
            mask = self._fold_mask(fold, n, x.device)  # [2K, N]
            if self.stage == "baseline":
                per_row = self._return_loss(self.baseline(x[:, : self.features.obs_dim]), returns)  # [2K, N]
                w = mask if weights is None else mask * weights.repeat(2, 1)
                return ((per_row * w).sum(-1) / w.sum(-1).clamp_min(1.0)).mean()
            with torch.no_grad():  # the chunk head on the frozen baseline's cross-fitted residual
                folds = self._head_values(self.baseline(x[:, : self.features.obs_dim]))  # [2K, N]
                other = mask[:k] * folds[k:] + mask[k:] * folds[:k]  # fold-0 rows read fold 1's and vice versa
            per_row = squared_error(self.ensemble(x)[..., 0], (returns - other) / self.return_norm.std)
        else:
            per_row = self._return_loss(self.ensemble(x), returns)  # [K, N]
        if weights is None:
            return per_row.mean()
        return ((per_row * weights).sum(-1) / weights.sum(-1).clamp_min(1.0)).mean()

    def member_scores(self, obs: TensorDictBase, chunks: torch.Tensor) -> torch.Tensor:
        """Each member's value of ``n`` candidate chunks per state, ``[K, B, n]``, in one forward pass.

        ``obs`` holds ``("observation", ...)`` of batch ``[B]``; ``chunks`` is ``[B, n, T, D]``.
        """
        out_device = chunks.device
        group, chunks = self.check_inputs(obs, chunks)
        b, n = chunks.shape[:2]
        with torch.no_grad():
            x_obs = self.features.obs(group)  # [B, O]
            x_chunk = self.features.chunk(chunks, self.features.pose_of(group))  # [B, n, T*D]
            # = member_values(cat([x_obs repeated n times, x_chunk])), the observation's share of
            # the first layer computed once per state
            values = self._chunk_values(self.ensemble.forward_grouped(x_obs, x_chunk))  # [K, B*n]
            if self.advantage:  # V_k(s), common to the state's n candidates
                values = values + self._state_values(x_obs).repeat_interleave(n, dim=1)
        return values.view(-1, b, n).to(out_device)

    def _return_loss(self, out: torch.Tensor, returns: torch.Tensor) -> torch.Tensor:
        """Per-member, per-row loss ``[K, N]`` of a return head's outputs ``[K, N, head]``."""
        if self.hl_gauss is None:
            return squared_error(out[..., 0], self.return_norm(returns))
        return self.hl_gauss.loss(out, returns)  # targets' histograms built once

    def score(self, obs: TensorDictBase, chunks: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(mean [B, n], std [B, n])`` over the members of :meth:`member_scores`."""
        std, mean = torch.std_mean(self.member_scores(obs, chunks), 0, correction=0)
        return mean, std
