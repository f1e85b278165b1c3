"""The latent plan critic's trainer (:class:`~rl.critics.latent.LatentPlanCritic`, ``critic=cql_latent``): :func:`fit_latent`.

* statistics: :meth:`LatentPlanCritic.fit_statistics_stream` over chunks of ``stats_rows``
  training rows; the returns must satisfy ``return_to_go = reward_k + gamma^k (1 - done_k)
  return_to_go(next)`` with ``cfg.gamma`` wherever the next decision (same ``episode``,
  ``t' = t + k``) is among the rows (else a ``ValueError``: the discount is the dataset's);
* phase 1, ``vae_epochs`` (history ``phase="vae"``): the plan VAE's warm start on minibatches, the
  decoder's reconstruction of the chunk plus ``kl_weight`` times the balanced KL to the
  state-conditioned prior (``kl_balance``); validation: its loss, reconstruction and KL with the
  posterior mean (``vae_val_recon``: the last epoch's reconstruction);
* the VAE is frozen: every row's plan ``z = tanh(mu_q(s, c))`` is encoded once, and its successor's
  ``z'`` (the next decision's plan, the prior's ``tanh(mu_p(s'))`` where the next decision is absent);
* phase 2, ``epochs`` (``phase="cql"``): AdamW on the twin Q nets with the CQL(H) loss of
  :mod:`rl.critics.cql` on ``(s, z, r_k, gamma^k, done_k, s', z')`` and ``cql_num_random`` uniform
  negatives ``z_i ~ U([-1, 1]^L)`` a row, the target nets Polyak-averaged by ``tau`` after each
  step; validation: the loss, its TD part, the gap ``E Q(z_i) - E Q(z)`` (``val_q_gap``) and R^2,
  Spearman and AUROC of ``min(Q_1, Q_2)(s, z)`` against the observed return and ``success``.

Rows stream from the decision table: the per-row backup scalars (returns, reward, discount
``gamma^k``, done, the successor's row, success) and the frozen plans ``z`` / ``z'`` (``latent_dim``
floats a row) stay in memory, the features are gathered (``pread``) and computed per batch.
"""

from __future__ import annotations

import time
from typing import Any

import torch
from tensordict import TensorDictBase

from rl import keys
from rl.critics.config import CQLLatentConfig
from rl.critics.cql import cql_h_loss, polyak_update, td_target
from rl.critics.evaluation import value_report
from rl.critics.latent import LatentPlanCritic, next_decision_index
from rl.critics.train_loop import Loop, batches, optimiser, step, success
from rl.data.table import gather
from rl.data.table import iter_chunks as table_chunks

#: the per-row columns of the latent critic's backup (a few bytes a row, held in memory)
_BACKUP_COLUMNS = (keys.RETURN_TO_GO, keys.REWARD_K, keys.EXEC_LEN, keys.DONE_K, keys.EPISODE, keys.DECISION_T)


def fit_latent(
    critic: LatentPlanCritic,
    cfg: CQLLatentConfig,
    table: TensorDictBase,
    train_rows: torch.Tensor,
    val_rows: torch.Tensor | None,
    device: torch.device,
    loop: Loop,
    stats_rows: int,
) -> None:
    """Fit ``critic`` in place on rows ``train_rows`` of the decision table ``table`` (its
    statistics included), validating on ``val_rows`` (``None``: no validation figures)."""
    critic.fit_statistics_stream(table_chunks(table.select(keys.OBS, keys.CHUNK), train_rows, stats_rows))
    train = _Transitions(critic, table, train_rows, cfg, device)
    val = None if val_rows is None else _Transitions(critic, table, val_rows, cfg, device)
    train.check_discount(cfg.gamma, "train_td")
    critic.to(device)
    gen = torch.Generator().manual_seed(cfg.seed)
    _fit_vae(critic, cfg, train, val, device, loop, gen)
    # the VAE is fixed from here on; encode every decision once, CQL(H) on the twin Q nets
    critic.eval()
    train.encode(critic, cfg.eval_batch_size)
    if val is not None:
        val.encode(critic, cfg.eval_batch_size)
    _fit_cql(critic, cfg, train, val, device, loop, gen)
    vae_rows = [h for h in loop.history if h["phase"] == "vae"]
    loop.extra["vae_val_recon"] = vae_rows[-1]["val_recon"] if vae_rows else float("nan")


class _Transitions:
    """Decision rows ``rows`` of a table for the latent critic on one device: the per-row backup
    scalars (returns, reward, discount ``gamma^k``, done, the successor's row, success) and, once
    :meth:`encode` ran, the plans ``z`` / ``z'``, in memory; the standardised features through
    :meth:`features`, :meth:`obs_at` and :meth:`next_obs_at`, gathered and computed per batch."""

    def __init__(
        self, critic: LatentPlanCritic, table: TensorDictBase, rows: torch.Tensor, cfg: CQLLatentConfig, device: torch.device
    ) -> None:
        f = critic.features
        _next_group(table, f.needs_pose, f.use_joints)  # the same check, before any training
        self.critic, self.rows = critic, rows
        self.now = table.select(keys.OBS, keys.CHUNK)
        self.next = table.select(keys.NEXT_OBS)
        td = gather(table.select(*[c for c in (*_BACKUP_COLUMNS, keys.SUCCESS) if c in table.keys()]), rows)
        self.returns = td.get(keys.RETURN_TO_GO).float().reshape(-1).to(device)
        self.reward = td.get(keys.REWARD_K).float().reshape(-1).to(device)
        k = td.get(keys.EXEC_LEN).reshape(-1)
        self.discount = (cfg.gamma ** k.double()).float().to(device)
        self.done = td.get(keys.DONE_K).reshape(-1).bool().to(device)
        self.next_index = next_decision_index(td.get(keys.EPISODE), td.get(keys.DECISION_T), k).to(device)
        rows_success = success(td)
        self.success = None if rows_success is None else rows_success.to(device)
        self.device = device
        self.z: torch.Tensor | None = None
        self.z_next: torch.Tensor | None = None

    def __len__(self) -> int:
        return int(self.returns.shape[0])

    def _read(self, part: TensorDictBase, idx: torch.Tensor) -> TensorDictBase:
        return gather(part, self.rows[idx.cpu()])

    @torch.no_grad()
    def features(self, idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(x_obs, x_chunk)`` of rows ``idx``."""
        x_obs, x_chunk = self.critic.features.decision_features(self._read(self.now, idx))
        return x_obs.to(self.device), x_chunk.to(self.device)

    @torch.no_grad()
    def obs_at(self, idx: torch.Tensor) -> torch.Tensor:
        return self.critic.features.obs(self._read(self.now.select(keys.OBS), idx).get(keys.OBS)).to(self.device)

    @torch.no_grad()
    def next_obs_at(self, idx: torch.Tensor) -> torch.Tensor:
        f = self.critic.features
        return f.obs(_next_group(self._read(self.next, idx), f.needs_pose, f.use_joints)).to(self.device)

    def check_discount(self, gamma: float, what: str) -> None:
        """``return_to_go = reward_k + gamma^k (1 - done_k) return_to_go(next)`` must hold where the next row exists."""
        has = self.next_index >= 0
        if not has.any():
            return
        nxt = self.next_index[has]
        backed_up = self.reward[has] + self.discount[has] * (~self.done[has]).float() * self.returns[nxt]
        err = float((backed_up - self.returns[has]).abs().max())
        tol = 1e-3 * max(1.0, float(self.returns.abs().max()))
        if err > tol:
            raise ValueError(
                f"{what}: return_to_go != reward_k + gamma**k * return_to_go(next decision) with "
                f"CriticConfig.gamma={gamma} (max error {err:.4g} > {tol:.2g}); gamma must equal the "
                "discount the dataset's returns and reward_k were computed with"
            )

    @torch.no_grad()
    def encode(self, critic: LatentPlanCritic, batch_size: int) -> None:
        """Freeze each row's plan ``z = tanh(mu_q)`` and its successor's ``z'`` (prior mean where none)."""
        vae = critic.vae
        z, prior_mean = [], []
        for s in range(0, len(self), batch_size):
            idx = torch.arange(s, min(len(self), s + batch_size), device=self.device)
            z.append(vae.encode_mean(*self.features(idx)))
            prior_mean.append(torch.tanh(vae.prior_params(self.next_obs_at(idx))[0]))
        has = (self.next_index >= 0).unsqueeze(-1)
        self.z = torch.cat(z)
        self.z_next = torch.where(has, self.z[self.next_index.clamp_min(0)], torch.cat(prior_mean))


def _next_group(td: TensorDictBase, needs_pose: bool, needs_joints: bool) -> TensorDictBase:
    group = td.get(keys.NEXT_OBS)
    for name, needed in (("pose", needs_pose), ("joints", needs_joints)):
        if needed and name not in group.keys():
            raise ValueError(f"the latent critic's features use {name}, so the data needs ('next_obs', {name!r})")
    return group


def _cql_batch_loss(
    critic: LatentPlanCritic,
    cfg: CQLLatentConfig,
    data: _Transitions,
    idx: torch.Tensor,
    gen: torch.Generator,
    obs: torch.Tensor | None = None,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """CQL(H) loss of rows ``idx``; ``obs``: their standardised observations when already at hand."""
    assert data.z is not None and data.z_next is not None
    obs = data.obs_at(idx) if obs is None else obs
    z = data.z[idx]
    b, m, latent = idx.numel(), cfg.cql_num_random, critic.latent_dim
    with torch.no_grad():
        next_q = critic.q_features(data.next_obs_at(idx), data.z_next[idx], target=True)  # [2, B]
        target = td_target(data.reward[idx], data.discount[idx], data.done[idx], next_q)
    z_random = (torch.rand(b, m, latent, generator=gen) * 2 - 1).to(obs.device)
    obs_all = torch.cat([obs, obs.unsqueeze(1).expand(b, m, obs.shape[-1]).reshape(b * m, -1)])
    q_all = critic.q_features(obs_all, torch.cat([z, z_random.reshape(b * m, latent)]))  # one forward
    q_data, q_random = q_all[:, :b], q_all[:, b:].reshape(-1, b, m)
    return cql_h_loss(q_data, q_random, target, cql_weight=cfg.cql_weight, temperature=cfg.cql_temperature)


def _fit_vae(
    critic: LatentPlanCritic,
    cfg: CQLLatentConfig,
    train: _Transitions,
    val: _Transitions | None,
    device: torch.device,
    loop: Loop,
    gen: torch.Generator,
) -> None:
    """Phase 1: the plan VAE's warm start (BC of the decoder, prior over plans)."""
    n = len(train)
    vae_params = list(critic.vae.parameters())
    opt_vae = optimiser(vae_params, cfg.vae_lr, cfg.weight_decay)
    kl = {"kl_weight": cfg.kl_weight, "kl_balance": cfg.kl_balance}
    for epoch in range(cfg.vae_epochs):
        critic.train()
        start, total = time.perf_counter(), 0.0
        for idx in batches(n, cfg.batch_size, gen, device):
            loss, _ = critic.vae.loss(*train.features(idx), **kl)
            step(opt_vae, loss, vae_params, cfg.grad_clip_norm)
            total += float(loss.detach()) * idx.numel()
        loop.step_time += time.perf_counter() - start
        loop.samples += n
        row: dict[str, Any] = {"phase": "vae", "epoch": epoch + 1, "train_loss": total / n}
        if val is not None:
            row.update(_eval_vae(critic, cfg, val))
        loop.record(row)


def _fit_cql(
    critic: LatentPlanCritic,
    cfg: CQLLatentConfig,
    train: _Transitions,
    val: _Transitions | None,
    device: torch.device,
    loop: Loop,
    gen: torch.Generator,
) -> None:
    """Phase 2: CQL(H) on the twin Q nets over the frozen plans, Polyak-averaged target nets."""
    n = len(train)
    q_params = list(critic.q.parameters())
    opt_q = optimiser(q_params, cfg.lr, cfg.weight_decay)
    for epoch in range(cfg.epochs):
        critic.train()
        start, total = time.perf_counter(), 0.0
        for idx in batches(n, cfg.batch_size, gen, device):
            loss, _ = _cql_batch_loss(critic, cfg, train, idx, gen)
            step(opt_q, loss, q_params, cfg.grad_clip_norm)
            polyak_update(critic.q_target, critic.q, cfg.tau)
            total += float(loss.detach()) * idx.numel()
        loop.step_time += time.perf_counter() - start
        loop.samples += n
        row: dict[str, Any] = {"phase": "cql", "epoch": cfg.vae_epochs + epoch + 1, "train_loss": total / n}
        if val is not None:
            row.update(_eval_latent(critic, cfg, val, gen))
        loop.record(row)


@torch.no_grad()
def _eval_vae(critic: LatentPlanCritic, cfg: CQLLatentConfig, val: _Transitions) -> dict[str, float]:
    critic.eval()
    sums = {"val_loss": 0.0, "val_recon": 0.0, "val_kl": 0.0}
    for start in range(0, len(val), cfg.eval_batch_size):
        obs, chunk = val.features(torch.arange(start, min(len(val), start + cfg.eval_batch_size), device=val.device))
        loss, info = critic.vae.loss(obs, chunk, kl_weight=cfg.kl_weight, kl_balance=cfg.kl_balance, sample=False)
        rows = obs.shape[0]
        sums["val_loss"] += float(loss) * rows
        sums["val_recon"] += float(info["recon"]) * rows
        sums["val_kl"] += float(info["kl"]) * rows
    return {k: v / len(val) for k, v in sums.items()}


@torch.no_grad()
def _eval_latent(critic: LatentPlanCritic, cfg: CQLLatentConfig, val: _Transitions, gen: torch.Generator) -> dict[str, float]:
    critic.eval()
    preds, loss_sum, gap_sum, td_sum = [], 0.0, 0.0, 0.0
    n = len(val)
    for start in range(0, n, cfg.eval_batch_size):
        idx = torch.arange(start, min(n, start + cfg.eval_batch_size), device=val.device)
        obs = val.obs_at(idx)
        loss, info = _cql_batch_loss(critic, cfg, val, idx, gen, obs)
        assert val.z is not None
        preds.append(critic.q_features(obs, val.z[idx]).min(dim=0).values)
        loss_sum += float(loss) * idx.numel()
        gap_sum += float(info["q_gap"]) * idx.numel()
        td_sum += float(info["td"]) * idx.numel()
    report = value_report(torch.cat(preds), val.returns, val.success)
    return {
        "val_loss": loss_sum / n,
        "val_td": td_sum / n,
        "val_q_gap": gap_sum / n,
        **{f"val_{k}": v for k, v in report.items()},
    }
