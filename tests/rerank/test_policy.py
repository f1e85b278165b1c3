"""RerankedPolicy: executes what the critic prefers, never executes garbage, stays in limits."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from rl import keys
from rl.envs.env import make_env
from rl.policies.scripted import make_scripted
from rerank.policy import RerankedPolicy
from rerank.select import ArgmaxSelector, LCBSelector, SoftmaxSelector, make_selector


class FixedCandidates:
    """A base policy that always proposes the same n distinct chunks (candidate i has value i)."""

    chunk_len, action_dim = 4, 3

    def reset(self, batch_size):
        pass

    def sample(self, obs, n):
        b = obs.batch_size[0]
        c = torch.arange(n, dtype=torch.float32)[None, :, None, None].expand(b, n, self.chunk_len, self.action_dim)
        return c.clone()


class PrefersValue:
    """Critic: score = -(chunk value - target)^2, so the candidate equal to `target` wins."""

    def __init__(self, target: float, std: torch.Tensor | None = None):
        self.target, self.std, self.state_dim = target, std, None

    def score(self, obs, chunks):
        mean = -((chunks[..., 0, 0] - self.target) ** 2)
        return mean, (self.std.expand_as(mean) if self.std is not None else torch.zeros_like(mean))


class NaNCritic:
    state_dim = None

    def score(self, obs, chunks):
        mean = torch.randn(chunks.shape[:2])
        mean[0, 2] = float("nan")
        return mean, torch.zeros_like(mean)


def _obs(b=3, s=5):
    return TensorDict({keys.OBS: TensorDict({"state": torch.zeros(b, s)}, [b])}, [b])


def test_executes_the_candidate_the_critic_prefers():
    pol = RerankedPolicy(FixedCandidates(), PrefersValue(target=5.0), n=8)
    for _ in range(5):
        chunk = pol.sample(_obs(), 1)
        assert torch.all(chunk == 5.0)
    info = pol.last_decision_info
    assert (info["chosen_index"] == 5).all()
    assert info["candidate_mean"].shape == (3, 8)


def test_non_finite_scores_fall_back_to_the_first_sample_and_are_counted():
    pol = RerankedPolicy(FixedCandidates(), NaNCritic(), n=4)
    chunk = pol.sample(_obs(), 1)
    assert torch.all(chunk[0] == 0.0)  # row 0 had a NaN: base sample 0
    assert pol.fallback_count == 1 and bool(pol.last_decision_info["fallback"][0])
    assert torch.isfinite(chunk).all()


def test_bad_observations_raise():
    pol = RerankedPolicy(FixedCandidates(), PrefersValue(1.0), n=2)
    obs = _obs()
    obs[keys.STATE][1, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        pol.sample(obs, 1)
    with pytest.raises(ValueError, match="observation"):
        pol.sample(TensorDict({"foo": torch.zeros(2, 3)}, [2]), 1)


def test_lcb_prefers_the_certain_candidate():
    std = torch.tensor([0.0, 10.0, 0.0, 0.0])
    # means: -(i-1.5)^2 -> candidates 1 and 2 tie at -0.25; candidate 1 has a huge std
    pol = RerankedPolicy(FixedCandidates(), PrefersValue(1.5, std=std), n=4, selector=LCBSelector(kappa=1.0))
    assert torch.all(pol.sample(_obs(1), 1) == 2.0)


def test_softmax_temperature_zero_is_argmax_and_high_temperature_spreads():
    mean = torch.tensor([[0.0, 1.0, 0.5]])
    assert int(SoftmaxSelector(0.0)(mean, torch.zeros_like(mean))) == 1
    g = torch.Generator().manual_seed(0)
    picks = [int(SoftmaxSelector(100.0)(mean, torch.zeros_like(mean), g)) for _ in range(200)]
    assert len(set(picks)) == 3
    with pytest.raises(ValueError, match="valid"):
        make_selector("best")
    with pytest.raises(ValueError):
        ArgmaxSelector()(torch.zeros(3), torch.zeros(3))


def test_nesting_and_module_forward():
    inner = RerankedPolicy(FixedCandidates(), PrefersValue(3.0), n=6)
    outer = RerankedPolicy(inner, PrefersValue(3.0), n=2)
    assert torch.all(outer.sample(_obs(2), 1) == 3.0)
    td = outer(_obs(2))
    assert td[keys.CHUNK].shape == (2, 4, 3) and td["pose_action"].shape == (2, 3)


def test_predict_sb3_style():
    pol = RerankedPolicy(FixedCandidates(), PrefersValue(2.0), n=4)
    action, state = pol.predict(np.zeros(5, np.float32))
    assert action.shape == (3,) and state is None and np.all(action == 2.0)
    batch, _ = pol.predict(np.zeros((4, 5), np.float32), deterministic=True)
    assert batch.shape == (4, 3)


class PrefersFarAway:
    """Critic that picks the chunk whose left tool goes furthest from the table centre."""

    state_dim = None

    def score(self, obs, chunks):
        return chunks[..., 0:3].norm(dim=-1).mean(-1), torch.zeros(chunks.shape[:2])


def test_any_selected_chunk_executes_inside_joint_limits():
    env = make_env("lift_cube", num_envs=4)
    td = env.reset()
    base = make_scripted("lift_cube", noise=1.0, seed=0)

    class Wild:  # a base whose candidates include absurd, unreachable targets
        chunk_len, action_dim = 16, 16

        def reset(self, b):
            pass

        def sample(self, obs, n):
            c = base.sample(obs, n)
            c[:, ::2, :, 0:3] += torch.randn_like(c[:, ::2, :, 0:3]) * 2.0
            return c

    pol = RerankedPolicy(Wild(), PrefersFarAway(), n=8)
    lo, hi = env.base_env.sims[0].index.lower, env.base_env.sims[0].index.upper
    for _ in range(6):
        chunk = pol.sample(td, 1)[:, 0]
        td["pose_action"] = chunk[:, 0]
        out = env.step(td)
        cmd = out["next", keys.JOINT_COMMAND].numpy()
        assert np.all(cmd >= lo - 1e-6) and np.all(cmd <= hi + 1e-6)
        td = out["next"].select(keys.OBS)


class HugeScores:
    """Finite scores whose sum overflows float32: they take the exact path and must not fall back."""

    state_dim = None

    def score(self, obs, chunks):
        mean = torch.full(chunks.shape[:2], 3e38)
        mean[:, 1] = 3.3e38
        return mean, torch.full_like(mean, 3e38)


def test_finite_scores_never_fall_back_and_info_is_complete():
    pol = RerankedPolicy(FixedCandidates(), HugeScores(), n=4)
    chunk = pol.sample(_obs(), 1)
    assert torch.all(chunk == 1.0) and pol.fallback_count == 0
    pol = RerankedPolicy(FixedCandidates(), PrefersValue(target=2.0), n=4)
    pol.sample(_obs(), 1)
    info = pol.last_decision_info
    assert set(info.keys()) == {"chosen_index", "chosen_mean", "chosen_std", "candidate_mean", "candidate_std", "fallback"}
    assert info.batch_size == torch.Size([3]) and not info["fallback"].any()
    assert torch.equal(info["chosen_mean"], info["candidate_mean"][:, 2])
    pol.sample(_obs(), 2)
    assert pol.last_decision_info is None  # several chunks per row: no per-row info


def test_reranked_rows_draw_from_their_own_noise_seeds():
    from rerank.random_critic import RandomCritic

    env = make_env("lift_cube", num_envs=4)
    obs = env.reset().select(keys.OBS).copy()
    obs[keys.NOISE_SEED] = torch.tensor([3, 1, 4, 1])
    for selector in (ArgmaxSelector(), SoftmaxSelector(temperature=0.5)):
        policy = RerankedPolicy(make_scripted("lift_cube", seed=0), RandomCritic(0), n=8, selector=selector)
        whole = policy.sample(obs, 2)
        twin = torch.cat([obs[1:2], obs[1:2]])  # the same observation and seed twice: the same draws
        again = policy.sample(twin, 2)
        assert torch.equal(again[0], again[1]) and torch.equal(again[0], whole[1])
        for i in range(4):
            assert torch.equal(policy.sample(obs[i : i + 1], 2)[0], whole[i])
        assert not torch.equal(whole[0, 0], whole[0, 1]), "the n reranked draws of a row must differ"
