"""RolloutRunner scheduling: aligned decisions, held slots, whole episodes."""

import torch

from rl import keys
from rl.collect import episode_spec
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
