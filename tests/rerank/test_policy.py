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
    pol = RerankedPolicy(FixedCandidates(), HugeScores(), n=4, selector=ArgmaxSelector())
    chunk = pol.sample(_obs(), 1)
    assert torch.all(chunk == 1.0) and pol.fallback_count == 0
    pol = RerankedPolicy(FixedCandidates(), PrefersValue(target=2.0), n=4)
    pol.sample(_obs(), 1)
    info = pol.last_decision_info
    assert set(info.keys()) == {
        "chosen_index",
        "chosen_mean",
        "chosen_std",
        "candidate_mean",
        "candidate_std",
        "fallback",
        "kept_base",
    }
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


# ----------------------------------------------------------------------------- common random numbers
class RecordingCritic:
    """Scores every candidate 0 and keeps the candidates it was shown."""

    state_dim = None

    def __init__(self):
        self.seen = None

    def score(self, obs, chunks):
        self.seen = chunks.clone()
        z = torch.zeros(chunks.shape[:2])
        return z, z.clone()


def _lift_obs(b=3, seed=5):
    env = make_env("lift_cube", num_envs=b)
    td = env.reset()
    td.set(keys.NOISE_SEED, torch.arange(b, dtype=torch.int64) + seed)
    return td


@pytest.mark.parametrize("base_name", ["scripted", "flow"])
def test_candidates_are_common_random_numbers_and_candidate_zero_is_the_base_draw(base_name, tmp_path):
    obs = _lift_obs()
    if base_name == "scripted":
        base = make_scripted("lift_cube", noise=1.0, seed=0)
    else:  # an untrained flow on the lift layout: its draws are what matters here, not their quality
        from rl.policies.features import task_frame, with_task_frame
        from rl.policies.flow import FlowChunkPolicy, FlowConfig
        from rl.policies.layout import ObsLayout

        rows = TensorDict({keys.OBS: obs[keys.OBS].clone(), keys.CHUNK: torch.zeros(3, 16, 16)}, [3])
        from rl.critics.train import task_state_names

        layout = ObsLayout.from_decisions(rows, task="lift_cube", state_names=task_state_names("lift_cube"))
        base = FlowChunkPolicy(with_task_frame(FlowConfig(device="cpu"), task_frame("lift_cube")), layout).eval()
    crit4, crit16 = RecordingCritic(), RecordingCritic()
    RerankedPolicy(base, crit4, n=4).sample(obs, 1)
    RerankedPolicy(base, crit16, n=16).sample(obs, 1)
    # reranked-of-4's candidates are the first 4 of reranked-of-16's, row by row
    assert torch.allclose(crit4.seen, crit16.seen[:, :4], atol=1e-6, rtol=0)
    # candidate 0 is the draw the base itself executes from this observation
    assert torch.equal(crit16.seen[:, 0], base.sample(obs, 1)[:, 0])  # bit for bit, also for a neural base
    # and the other candidates are real draws, not copies of it
    assert not torch.allclose(crit16.seen[:, 1], crit16.seen[:, 0])


def test_the_safe_selector_records_when_it_kept_the_base():
    pol = RerankedPolicy(FixedCandidates(), PrefersValue(target=3.0, std=torch.tensor(5.0)), n=4)
    assert pol.selector.name == "safe"  # the default
    chunk = pol.sample(_obs(), 1)
    info = pol.last_decision_info
    # the critic prefers candidate 3 by 9 in value but disagrees by sqrt(50) ~ 7.1 only: taken
    assert (info["chosen_index"] == 3).all() and not info["kept_base"].any()
    pol = RerankedPolicy(FixedCandidates(), PrefersValue(target=3.0, std=torch.tensor(10.0)), n=4)
    chunk = pol.sample(_obs(), 1)
    info = pol.last_decision_info
    assert (info["chosen_index"] == 0).all() and info["kept_base"].all() and torch.all(chunk == 0.0)


class BadBase:
    chunk_len, action_dim = 4, 3

    def __init__(self, out):
        self.out = out

    def reset(self, batch_size):
        pass

    def sample(self, obs, n):
        return self.out(obs.batch_size[0], n)


@pytest.mark.parametrize(
    "out, error, match",
    [
        (lambda b, n: None, TypeError, r"returned NoneType; expected a finite float tensor \[3, 2, 4, 3\]"),
        (lambda b, n: torch.zeros(b, n, 4, 3, dtype=torch.int64), TypeError, "returned dtype torch.int64"),
        (lambda b, n: torch.zeros(b, n, 5, 3), ValueError, r"returned shape \(3, 2, 5, 3\)"),
        (lambda b, n: torch.full((b, n, 4, 3), float("nan")), ValueError, "returned NaN or inf"),
    ],
)
def test_a_base_that_returns_the_wrong_thing_is_named_with_what_was_expected(out, error, match):
    pol = RerankedPolicy(BadBase(out), PrefersValue(target=0.0), n=2, selector=ArgmaxSelector())
    with pytest.raises(error, match=match):
        pol.sample(_obs(), 1)


def test_a_critic_its_own_estimate_distrusts_is_gated_by_the_safe_selector_only():
    critic = PrefersValue(target=3.0)  # certain (std 0): the safe rule alone would take candidate 3
    critic.within_state = {"better_than_random": False, "regret_ratio": 1.4, "regret_ratio_ci": [0.8, 2.1]}
    pol = RerankedPolicy(FixedCandidates(), critic, n=4)
    chunk = pol.sample(_obs(), 1)
    info = pol.last_decision_info
    assert torch.all(chunk == 0.0) and (info["chosen_index"] == 0).all() and info["kept_base"].all()
    # argmax is not gated; a critic never measured, or measured better than random, is trusted
    assert torch.all(RerankedPolicy(FixedCandidates(), critic, n=4, selector=ArgmaxSelector()).sample(_obs(), 1) == 3.0)
    for ws in (None, {"better_than_random": None}, {"better_than_random": True}):
        critic.within_state = ws
        assert torch.all(RerankedPolicy(FixedCandidates(), critic, n=4).sample(_obs(), 1) == 3.0)
    critic.within_state = {"better_than_random": False}
    assert torch.all(
        RerankedPolicy(FixedCandidates(), critic, n=4, selector=make_selector("safe", gate=False)).sample(_obs(), 1) == 3.0
    )


# ----------------------------------------------------------------------------- the typed config (policy=reranked)
def test_build_reranked_takes_exactly_the_schemas_fields_and_a_seed():
    """No catch-all: a field the schema lacks cannot reach it unnoticed, and none it has is dropped
    (``name``, ``_target_`` and ``_recursive_`` are read by build_policy and Hydra)."""
    import inspect
    from dataclasses import fields

    from rerank.config import RerankedPolicyConfig
    from rerank.policy import build_reranked

    params = inspect.signature(build_reranked).parameters
    assert all(p.kind == p.POSITIONAL_OR_KEYWORD for p in params.values())
    assert set(params) == {f.name for f in fields(RerankedPolicyConfig)} - {"name", "_target_", "_recursive_"} | {"seed"}


def test_a_reranked_config_is_built_typed_or_from_a_mapping_and_an_unknown_key_is_refused():
    from rerank.config import RerankedPolicyConfig
    from rl.policies.loading import build_policy

    base = {"name": "scripted", "task_name": "lift_cube", "noise": 0.5}
    typed_policy = build_policy(RerankedPolicyConfig(base=base, critic_path="random", n=3, selector="argmax"), seed=0)
    mapped = build_policy({"name": "reranked", "base": base, "critic_path": "random", "n": 3, "selector": "argmax"}, seed=0)
    for policy in (typed_policy, mapped):
        assert isinstance(policy, RerankedPolicy) and policy.n == 3 and policy.selector.name == "argmax"
        assert policy.base.chunk_len == policy.chunk_len == 16
    with pytest.raises(ValueError, match=r"unknown key 'nn': did you mean 'n'\?"):
        build_policy({"name": "reranked", "base": base, "critic_path": "random", "nn": 3}, seed=0)
    # the base is typed too, as build_reranked builds it (Hydra's instantiate wraps the ValueError it raises)
    with pytest.raises(Exception, match=r"ScriptedPolicyConfig: unknown key 'noize': did you mean 'noise'\?"):
        build_policy(RerankedPolicyConfig(base={**base, "noize": 1.0}, critic_path="random"), seed=0)
