"""Latent plan critic: CQL conservatism, scoring, proposals, the backup's bookkeeping."""

from __future__ import annotations

import copy

import pytest
import torch

from rl import keys
from rl.critics import CQLLatentConfig, LatentPlanCritic, train_critic
from rl.critics.cql import cql_h_loss, td_target
from rl.critics.latent import next_decision_index

from tests.rl.synthetic_decisions import GAMMA, make_decisions


def test_cql_is_conservative_on_held_out_states(latent_run, rollout_split, record_property) -> None:
    critic, metrics = latent_run
    _, val = rollout_split
    assert isinstance(critic, LatentPlanCritic)
    obs = val
    z_data = critic.encode(obs, val.get(keys.CHUNK).unsqueeze(1))  # [B, 1, 16]
    z_rand = torch.rand(val.shape[0], 8, critic.latent_dim, generator=torch.Generator().manual_seed(0)) * 2 - 1
    q_data = critic.q_values(obs, z_data)  # [2, B, 1]
    q_rand = critic.q_values(obs, z_rand)  # [2, B, 8]
    gap = float(q_rand.mean() - q_data.mean())
    record_property("cql_val_q_gap", gap)
    print(f"CQL: mean Q(s, z_random) - mean Q(s, z_data) = {gap:.3f}; val spearman {metrics['val_spearman']:.3f}")
    assert q_rand.mean() < q_data.mean()
    assert metrics["val_q_gap"] < 0
    assert metrics["val_spearman"] > 0.1  # it also ranks the held-out decisions
    assert [h["phase"] for h in metrics["history"]][:5] == ["vae"] * 5


def test_latent_score_is_min_of_two_and_half_gap(latent_run, rollout_split) -> None:
    critic, _ = latent_run
    _, val = rollout_split
    b, n = 4, 3
    chunks = val[: b * n].get(keys.CHUNK).view(b, n, 4, 16)
    obs = val[:b]
    calls = {"posterior": [], "q": []}
    encode, q_forward = critic.vae.encode_mean_grouped, critic.q.forward_grouped
    critic.vae.encode_mean_grouped = lambda o, c: calls["posterior"].append(tuple(c.shape)) or encode(o, c)
    critic.q.forward_grouped = lambda o, z: calls["q"].append(tuple(z.shape)) or q_forward(o, z)
    try:
        mean, std = critic.score(obs, chunks)
    finally:
        del critic.vae.encode_mean_grouped, critic.q.forward_grouped
    # one batched call each, on all candidates of all states
    assert calls == {"posterior": [(b, n, critic.features.chunk_dim)], "q": [(b, n, critic.latent_dim)]}
    # equal to the plain path: encode (posterior on the concatenated inputs), then both Q nets
    q = critic.q_values(obs, critic.encode(obs, chunks))
    assert mean.shape == std.shape == (b, n)
    torch.testing.assert_close(mean, q.min(0).values, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(std, (q[0] - q[1]).abs() / 2, atol=1e-5, rtol=1e-5)
    changed = copy.deepcopy(critic)
    with torch.no_grad():  # the cached posterior weights follow weight updates
        changed.score(obs, chunks)
        changed.vae.posterior[0].weight.mul_(1.5)
        q = changed.q_values(obs, changed.encode(obs, chunks))
        mean2, std2 = changed.score(obs, chunks)
    torch.testing.assert_close(mean2, q.min(0).values, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(std2, (q[0] - q[1]).abs() / 2, atol=1e-5, rtol=1e-5)


def test_propose_decodes_prior_plans_near_the_tool(latent_run, rollout_split) -> None:
    critic, _ = latent_run
    _, val = rollout_split
    obs = val[:6]
    gen = torch.Generator().manual_seed(3)
    chunks = critic.propose(obs, 5, generator=gen)
    assert chunks.shape == (6, 5, 4, 16) and torch.isfinite(chunks).all()
    again = critic.propose(obs, 5, generator=torch.Generator().manual_seed(3))
    assert torch.equal(chunks, again)
    # decoded plans start near the current left tool position, as the data's chunks do
    first = (chunks[:, :, 0, 0:3] - obs.get(keys.POSE)[:, None, 0:3]).norm(dim=-1).mean()
    data_first = (val.get(keys.CHUNK)[:, 0, 0:3] - val.get(keys.POSE)[:, 0:3]).norm(dim=-1).mean()
    assert first < 3 * data_first
    mean, _ = critic.score(obs, chunks)
    assert mean.shape == (6, 5)


def test_next_decision_index_follows_episode_and_t() -> None:
    episode = torch.tensor([0, 0, 0, 1, 1, 0])
    t = torch.tensor([0, 2, 4, 0, 3, 7])
    k = torch.tensor([2, 2, 2, 3, 3, 1])
    # row 2 (t=4, k=2) -> t=6 is missing; row 5 (t=7) is the last; row 4 (t=3) has no successor
    assert next_decision_index(episode, t, k).tolist() == [1, 2, -1, 4, -1, -1]
    with pytest.raises(ValueError, match="share the same"):
        next_decision_index(torch.tensor([0, 0]), torch.tensor([1, 1]), torch.tensor([1, 1]))


def test_td_target_and_cql_loss_by_hand() -> None:
    y = td_target(
        torch.tensor([1.0, 0.5]),
        torch.tensor([0.81, 0.9]),
        torch.tensor([False, True]),
        torch.tensor([[2.0, 5.0], [3.0, 1.0]]),
    )
    assert y.tolist() == pytest.approx([1.0 + 0.81 * 2.0, 0.5])
    q_data = torch.tensor([[1.0], [2.0]])
    q_rand = torch.tensor([[[0.0, 1.0]], [[2.0, 2.0]]])
    loss, info = cql_h_loss(q_data, q_rand, torch.tensor([1.0]), cql_weight=1.0)
    lse1 = torch.logsumexp(torch.tensor([1.0, 0.0, 1.0]), 0)
    lse2 = torch.logsumexp(torch.tensor([2.0, 2.0, 2.0]), 0)
    assert float(loss) == pytest.approx(float(0.5 * 1.0 + (lse1 - 1.0) + (lse2 - 2.0)), abs=1e-6)


def test_gamma_inconsistent_with_the_returns_is_refused() -> None:
    td = make_decisions(20, gamma=GAMMA)
    cfg = CQLLatentConfig(gamma=0.5, epochs=1, vae_epochs=0, device="cpu")
    with pytest.raises(ValueError, match="gamma=0.5"):
        train_critic(cfg, td, None, progress=False)


def test_latent_rejects_mc_fields_and_missing_keys() -> None:
    td = make_decisions(10)
    with pytest.raises(TypeError, match="loss"):  # the latent critic's config has no loss: it trains on the TD error
        CQLLatentConfig(loss="hl_gauss", device="cpu")
    with pytest.raises(ValueError, match=r"^CQLLatentConfig: unknown key 'loss'"):
        train_critic({"name": "cql_latent", "loss": "hl_gauss"}, td, None, progress=False)
    with pytest.raises(ValueError, match="reward_k"):
        train_critic(CQLLatentConfig(device="cpu"), td.exclude(keys.REWARD_K), None, progress=False)
