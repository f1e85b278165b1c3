"""RolloutRunner scheduling: aligned decisions, held slots, whole episodes."""

import torch

from rl import keys
from rl.data.rollout import episode_spec
from rl.data.rollout import RolloutRunner
from rl.envs.env import make_env
from rl.policies.scripted import make_scripted


class CountingPolicy:
    """The scripted policy, recording the batch size of every call."""

    def __init__(self, task):
        self.inner = make_scripted(task_name=task, noise=1.0, chunk_len=16)
        self.chunk_len = self.inner.chunk_len
        self.calls = []

    def reset(self, b):
        self.inner.reset(b)

    def sample(self, obs, n):
        self.calls.append(obs.batch_size[0])
        return self.inner.sample(obs, n)


def _run(align, episodes=10, b=4):
    env = make_env("reach", num_envs=b)
    policy = CountingPolicy("reach")
    runner = RolloutRunner(env, policy, replan_every=4, gamma=0.9, align_decisions=align)
    records = []
    runner.run([episode_spec("reach", "seen", 0, e) for e in range(episodes)], records.append)
    return runner, policy, records


def test_aligned_decisions_call_the_policy_once_per_replan_period_and_keep_episodes_whole():
    runner, policy, records = _run(align=True)
    assert sorted(r.episode for r in records) == list(range(10))
    for r in records:
        n = r.steps.shape[0]
        assert bool(r.steps["next", "done"][-1]) and not r.steps["next", "done"][:-1].any()
        assert r.steps[keys.STEP].tolist() == list(range(n))
        t = r.decisions[keys.DECISION_T].tolist()
        assert t == list(range(0, n, 4)) and r.decisions[keys.EXEC_LEN].sum() == n
        # the decision rows' observations are the step rows' at their t
        assert torch.equal(r.decisions[keys.OBS]["state"], r.steps[keys.OBS]["state"][t])
    assert runner.env_steps == sum(r.steps.shape[0] for r in records)
    _, unaligned, _ = _run(align=False)
    assert len(policy.calls) < len(unaligned.calls)  # fewer, larger policy calls


def test_unaligned_and_aligned_runs_record_the_same_structure():
    _, _, a = _run(align=True, episodes=6)
    _, _, b = _run(align=False, episodes=6)
    ka = sorted(map(str, a[0].decisions.keys(True, True)))
    kb = sorted(map(str, b[0].decisions.keys(True, True)))
    assert ka == kb and sorted(map(str, a[0].steps.keys(True, True))) == sorted(map(str, b[0].steps.keys(True, True)))


def _records(task, specs, num_envs, align=True):
    env = make_env(task, num_envs=num_envs)
    runner = RolloutRunner(
        env,
        make_scripted(task_name=task, noise=1.0, chunk_len=16, seed=num_envs),
        replan_every=8,
        gamma=0.99,
        align_decisions=align,
        noise_seed=11,
    )
    out = {}
    runner.run(specs, lambda r: out.__setitem__(r.episode, r))
    return out


def test_an_episode_records_the_same_whatever_batch_it_runs_in():
    specs = [episode_spec("lift_cube", "seen", 0, e) for e in range(6)]
    a = _records("lift_cube", specs, num_envs=2)
    b = _records("lift_cube", specs[::-1], num_envs=3, align=False)  # other companions, other order, other schedule
    assert sorted(a) == sorted(b) == list(range(6))
    for e in range(6):
        assert a[e].start_digest == b[e].start_digest
        for table in ("steps", "decisions"):
            ta, tb = getattr(a[e], table), getattr(b[e], table)
            assert sorted(map(str, ta.keys(True, True))) == sorted(map(str, tb.keys(True, True)))
            for key in ta.keys(True, True):
                assert torch.equal(ta[key], tb[key]), f"episode {e}: {table} {key} depends on the batch"
    # and the episodes do differ from one another (the noise is per episode, not shared)
    assert len({float(a[e].decisions[keys.CHUNK][0].sum()) for e in range(6)}) == 6


def test_the_runner_refuses_an_env_that_ignores_the_start_request():
    import pytest

    env = make_env("reach", num_envs=2)
    base, original = env.base_env, env.base_env._reset
    base._reset = lambda td=None, **kw: original(None, **kw)  # drops the request (and so draws other starts)
    runner = RolloutRunner(env, make_scripted(task_name="reach", noise=1.0, chunk_len=16), replan_every=8)
    with pytest.raises(RuntimeError, match="did not start from the requested seed"):
        runner.run([episode_spec("reach", "seen", 0, e) for e in range(2)], lambda r: None)


def test_returns_are_recorded_undiscounted_and_discounted():
    rec = _records("reach", [episode_spec("reach", "seen", 0, 0)], num_envs=1)[0]
    rewards = rec.steps["next", "reward"].reshape(-1).double()
    assert rec.episode_return == float(rewards.sum())
    disc = sum(0.99**t * float(r) for t, r in enumerate(rewards))
    assert abs(rec.discounted_return - disc) < 1e-5 and rec.discounted_return == float(rec.steps[keys.RETURN_TO_GO][0])
