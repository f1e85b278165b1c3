"""MC critic: accuracy on a known smooth return, ensemble spread, score shapes and batching."""

from __future__ import annotations

import math

import pytest
import torch

from rl import keys
from rl.critics import Critic, MCConfig, MCCritic, train_critic

from tests.rl.critics.conftest import MC_TEST_CONFIG
from tests.rl.synthetic_decisions import make_gym_decisions


def test_mc_mse_fits_a_smooth_return(mc_mse_run, record_property) -> None:
    critic, metrics = mc_mse_run
    record_property("mc_mse_val_r2", metrics["val_r2"])
    print(f"MC mse: val R2 {metrics['val_r2']:.4f}, spearman {metrics['val_spearman']:.4f}")
    assert isinstance(critic, MCCritic) and isinstance(critic, Critic)
    assert metrics["val_r2"] >= 0.95
    assert metrics["val_spearman"] >= 0.95
    assert len(metrics["history"]) == MC_TEST_CONFIG["epochs"]
    assert {"train_loss", "val_loss", "val_r2", "val_spearman", "val_auroc"} <= set(metrics["history"][0])
    assert metrics["train_samples_per_s"] > 0


def test_mc_hl_gauss_fits_a_smooth_return(mc_hl_run, record_property) -> None:
    critic, metrics = mc_hl_run
    record_property("mc_hl_gauss_val_r2", metrics["val_r2"])
    print(f"MC hl_gauss: val R2 {metrics['val_r2']:.4f}, spearman {metrics['val_spearman']:.4f}")
    lo, hi = critic.value_range()
    assert lo < 0.0 and hi > 2.0  # spans the training returns with margin
    assert metrics["val_r2"] >= 0.9
    assert metrics["val_spearman"] >= 0.95


def test_predict_matches_the_reported_validation_r2(mc_mse_run, smooth_split) -> None:
    critic, metrics = mc_mse_run
    _, val = smooth_split
    mean, _ = critic.predict(val)
    y = val.get(keys.RETURN_TO_GO)
    r2 = 1 - float(((mean - y) ** 2).sum() / ((y - y.mean()) ** 2).sum())
    assert r2 == pytest.approx(metrics["val_r2"], abs=1e-4)


def test_score_shapes_and_one_batched_forward(mc_mse_run, smooth_split) -> None:
    critic, _ = mc_mse_run
    _, val = smooth_split
    b, n = 3, 5
    obs = val[:b]
    chunks = val[: b * n].get(keys.CHUNK).view(b, n, *val.get(keys.CHUNK).shape[1:])
    calls: list[tuple[tuple[int, ...], tuple[int, ...]]] = []
    grouped = critic.ensemble.forward_grouped

    def counted(shared, rows):
        calls.append((tuple(shared.shape), tuple(rows.shape)))
        return grouped(shared, rows)

    critic.ensemble.forward_grouped = counted
    try:
        mean, std = critic.score(obs, chunks)
    finally:
        del critic.ensemble.forward_grouped
    obs_dim = critic.features.obs_dim
    # every candidate of every state in one forward, the observation features once per state
    assert calls == [((b, obs_dim), (b, n, critic.in_dim - obs_dim))]
    assert mean.shape == std.shape == (b, n) and mean.dtype == std.dtype == torch.float32
    # the grouped forward equals the plain one on [x_obs repeated n times, x_chunk]
    with torch.no_grad():
        x_obs = critic.features.obs(obs.get(keys.OBS))
        x_chunk = critic.features.chunk(chunks, critic.features.pose_of(obs.get(keys.OBS)))
        x = torch.cat([x_obs.unsqueeze(1).expand(b, n, obs_dim), x_chunk], -1).reshape(b * n, -1)
        values = critic.member_values(x)
    torch.testing.assert_close(mean, values.mean(0).view(b, n), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(std, values.std(0, correction=0).view(b, n), atol=1e-5, rtol=1e-5)
    # each entry equals scoring that (state, chunk) alone
    m01, s01 = critic.score(obs[1:2], chunks[1:2, 3:4])
    assert torch.allclose(mean[1, 3], m01[0, 0], atol=1e-5) and torch.allclose(std[1, 3], s01[0, 0], atol=1e-5)


def test_ensemble_std_is_member_disagreement(mc_mse_run, smooth_split) -> None:
    critic, _ = mc_mse_run
    _, val = smooth_split
    obs, chunks = val[:16], val[:16].get(keys.CHUNK).unsqueeze(1)
    _, std = critic.score(obs, chunks)
    assert (std > 0).all()
    # far from the data the members disagree more than on it
    far = chunks + 3.0
    _, std_far = critic.score(obs, far)
    assert std_far.mean() > std.mean()
    # all members equal -> exactly zero spread, and the mean is that member's value
    tied = MCCritic(critic.cfg, critic.layout)
    tied.load_state_dict(critic.state_dict())
    x = torch.cat([tied.features.obs(obs.get(keys.OBS)), tied.features.chunk(chunks[:, 0], None)], -1)
    member0 = tied.member_values(x)[0]
    tied.ensemble.broadcast_member(0)
    mean_t, std_t = tied.score(obs, chunks)
    assert torch.equal(std_t, torch.zeros_like(std_t))
    assert torch.allclose(mean_t[:, 0], member0, atol=1e-5)


def test_single_member_has_zero_std() -> None:
    td = make_gym_decisions(200)
    cfg = MCConfig(ensemble_size=1, hidden_sizes=[16], epochs=2, device="cpu")
    critic, metrics = train_critic(cfg, td[:150], td[150:], progress=False)
    _, std = critic.score(td[:4], td[:4].get(keys.CHUNK).unsqueeze(1))
    assert torch.equal(std, torch.zeros(4, 1))
    assert math.isfinite(metrics["val_r2"])


def test_gym_dataset_without_pose_trains_and_scores() -> None:
    td = make_gym_decisions(600, state_dim=5, chunk_len=2, action_dim=3)
    cfg = MCConfig(hidden_sizes=[32, 32], epochs=15, lr=3e-3, batch_size=64, device="cpu")
    critic, metrics = train_critic(cfg, td[:450], td[450:], progress=False, task="toy-v0")
    assert metrics["val_spearman"] > 0.8
    mean, std = critic.score(td[:2], torch.zeros(2, 7, 2, 3))
    assert mean.shape == std.shape == (2, 7)


@pytest.fixture(scope="module")
def mc_advantage_run(smooth_split):
    train, val = smooth_split
    return train_critic(
        MCConfig(**MC_TEST_CONFIG, loss="hl_gauss", target="advantage"), train, val, progress=False, task="synthetic_reach"
    )


def _within_state(critic, val, n=12, seed=3):
    """Mean within-state Spearman of ``critic`` on ``n`` random chunks at each of 64 validation
    states, against the known smooth return."""
    from rl.ranking import within_state_spearman
    from tests.rl.synthetic_decisions import smooth_return

    g = torch.Generator().manual_seed(seed)
    states = val[:64]
    base = states.get(keys.CHUNK)  # [64, T, D]
    cands = base[:, None] + 0.15 * torch.randn(64, n, *base.shape[1:], generator=g) * (torch.arange(16) < 3).float()
    cands[..., 7] = torch.rand(64, n, 1, generator=g)  # the gripper entry the return also reads
    truth = torch.stack([smooth_return(states[keys.STATE], cands[:, j]) for j in range(n)], 1)
    pred = critic.score(states, cands)[0]
    return within_state_spearman(pred.numpy(), truth.numpy())


def test_the_advantage_target_fits_the_return_and_ranks_at_one_state(mc_advantage_run, mc_hl_run, smooth_split, tmp_path):
    critic, metrics = mc_advantage_run
    _, val = smooth_split
    assert critic.advantage and hasattr(critic, "baseline")
    # the value is still the return: V(s) + A(s, c)
    assert metrics["val_r2"] >= 0.85 and metrics["val_spearman"] >= 0.9
    rho_adv, rho_ret = _within_state(critic, val), _within_state(mc_hl_run[0], val)
    print(f"within-state Spearman: advantage {rho_adv:.3f}, return {rho_ret:.3f}")
    # it orders candidates at one state (far above 0) about as well as the return target does
    assert rho_adv >= 0.4 and rho_adv >= rho_ret - 0.1
    # members: [K, B, n], whose mean and std are score()'s
    chunks = val[:5].get(keys.CHUNK).unsqueeze(1).expand(5, 3, -1, -1)
    members = critic.member_scores(val[:5], chunks)
    std, mean = torch.std_mean(members, 0, correction=0)
    got_mean, got_std = critic.score(val[:5], chunks)
    assert members.shape == (5, 5, 3) and torch.allclose(mean, got_mean) and torch.allclose(std, got_std)
    # the checkpoint keeps the baseline: the same scores after a round trip
    from rl.critics import load

    again = load(critic.save(tmp_path / "critic.pt"))
    assert again.advantage and torch.equal(again.score(val[:5], chunks)[0], got_mean)


def test_an_unknown_target_is_refused() -> None:
    with pytest.raises(ValueError, match="target"):
        MCConfig(target="q")
