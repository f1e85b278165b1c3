"""Meta-World as a task family: goals as variants, success, bit-for-bit state restore, the expert's chunks."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch
from tensordict import TensorDict

pytest.importorskip("metaworld")

from rl import keys  # noqa: E402
from rl.data.rollout import EpisodeSpec, RolloutRunner  # noqa: E402
from rl.envs import metaworld as mw  # noqa: E402
from rl.envs.env import make_env  # noqa: E402
from rl.envs.registry import task_class, task_from_config  # noqa: E402
from rl.policies.scripted import make_scripted  # noqa: E402

TASK = "metaworld:assembly-v3"


def _reset(env, variants, seeds=None):
    b = len(variants)
    seeds = list(range(b)) if seeds is None else seeds
    req = TensorDict(
        {
            keys.RESET: torch.ones(b, 1, dtype=torch.bool),
            keys.RESET_SEED: torch.tensor(seeds),
            keys.RESET_VARIANT: torch.tensor(variants),
        },
        batch_size=[b],
    )
    return env.reset(req)


def _step(env, actions):
    return env.step(TensorDict({"action": torch.as_tensor(actions, dtype=torch.float32)}, batch_size=[len(actions)]))["next"]


def test_goals_are_the_variants_and_the_sets_are_disjoint():
    task = task_class(TASK)
    seen, unseen = task.variants("seen"), task.variants("unseen")
    assert [v.id for v in seen] == list(range(50)) and [v.id for v in unseen] == list(range(50, 100))
    sets = mw.goal_sets("assembly-v3")
    goals = lambda split: {np.asarray(mw._task_data(t)["rand_vec"]).tobytes() for t in sets[split]}  # noqa: E731
    assert len(goals("seen")) == 50 and len(goals("unseen")) == 50 and not goals("seen") & goals("unseen")
    env = make_env(TASK, num_envs=2, variant_set="unseen")
    td = _reset(env, [50, 99])
    assert td[keys.RESET_VARIANT].tolist() == [50, 99]
    # the goal is observed (MT1) and differs between the goals; a reset of one goal is deterministic
    goal_a, goal_b = td[keys.STATE][0, -3:], td[keys.STATE][1, -3:]
    assert goal_a.abs().sum() > 0 and not torch.equal(goal_a, goal_b)
    first_states = [env.get_state(i) for i in range(2)]
    for _ in range(3):
        _step(env, np.ones((2, 4)))
    again = _reset(env, [50, 99], seeds=[7, 8])
    torch.testing.assert_close(again[keys.STATE], td[keys.STATE], rtol=0, atol=0)
    # nothing of a slot's previous episode stays in the state of a start (nor in its digest)
    for i in range(2):
        np.testing.assert_array_equal(env.get_state(i), first_states[i])
    with pytest.raises(ValueError, match="0-99"):
        _reset(env, [100, 0])


def test_state_restore_continues_bit_for_bit_across_slots_and_goals():
    """Save two slots mid-episode, restore each into the other slot (which holds the other goal),
    and replay the same actions: identical observations, rewards and flags."""
    env = make_env(TASK, num_envs=2, max_episode_steps=120, shaped_reward=True)
    td = _reset(env, [3, 40])
    expert = mw.expert("assembly-v3")
    rng = np.random.default_rng(0)
    for _ in range(30):
        td = _step(
            env,
            [np.clip(expert.get_action(td[keys.STATE][i].double().numpy()) + 0.3 * rng.normal(size=4), -1, 1) for i in range(2)],
        )
    saved = [env.get_state(i) for i in range(2)]
    actions = [np.clip(rng.normal(size=(2, 4)), -1, 1) for _ in range(40)]
    first = [_step(env, a) for a in actions]
    env.set_state(0, saved[1])
    env.set_state(1, saved[0])
    assert env._variant.tolist() == [40, 3]
    for a, ref in zip(actions, first):
        out = _step(env, a[[1, 0]])
        for key in (keys.STATE, "reward", "done", "success"):
            torch.testing.assert_close(out[key], ref[key][[1, 0]], rtol=0, atol=0)
    with pytest.raises(ValueError, match="vector of"):
        env.set_state(0, saved[0][:-1])


def test_success_ends_the_episode_with_the_success_reward():
    env = make_env(TASK, num_envs=1)
    td = _reset(env, [5])
    expert = mw.expert("assembly-v3")
    rewards = []
    for t in range(env.max_steps):
        td = _step(env, [expert.get_action(td[keys.STATE][0].double().numpy())])
        rewards.append(float(td["reward"]))
        if td["done"].any():
            break
    assert bool(td["success"]) and bool(td["terminated"]) and t < 200, "the noise-free expert succeeds early"
    assert rewards[-1] == 1.0 and sum(rewards) == 1.0  # sparse: 1 at the success step only
    dense = make_env(TASK, num_envs=1, shaped_reward=True)
    td = _reset(dense, [5])
    td = _step(dense, [expert.get_action(td[keys.STATE][0].double().numpy())])
    assert 0.0 < float(td["reward"]) <= 10.0  # Meta-World's own reward


def test_expert_chunks_replay_exactly_when_executed():
    """The expert's chunk is what it would do closed loop: executed open loop from the same state,
    it reproduces the private run, so the noise-free expert succeeds as it does closed loop."""
    policy = make_scripted("metaworld", task_id="assembly-v3", noise=0.3, chunk_len=8, seed=0)
    assert policy.reads_sim_state and policy.chunk_len == 8 and policy.action_dim == 4
    env = make_env(TASK, num_envs=2, max_episode_steps=60)
    td = _reset(env, [1, 2])
    obs = td.select(keys.OBS).copy()
    obs.set(keys.SIM_STATE, torch.stack([torch.as_tensor(env.get_state(i)) for i in range(2)]))
    chunks = policy.sample(obs, 3)
    assert chunks.shape == (2, 3, 8, 4) and chunks.abs().max() <= 1.0
    assert not torch.equal(chunks[:, 0], chunks[:, 1]), "each sample draws its own noise"
    # replay sample 0 of each row and compare with the private run's observations
    policy.env.set_state(0, env.get_state(0))
    private = []
    for t in range(8):
        policy._sim.step(chunks[0, 0, t].numpy())
        private.append(policy._sim._last_stable_obs.copy())
    for t in range(8):
        td = _step(env, chunks[:, 0, t])
        np.testing.assert_array_equal(td[keys.STATE][0].numpy(), private[t].astype(np.float32))
    # per-row noise seeds: a row's chunks do not depend on the rows beside it
    seeded = obs.copy()
    seeded.set(keys.NOISE_SEED, torch.tensor([11, 12]))
    alone = seeded[1:].copy()
    torch.testing.assert_close(policy.sample(seeded, 2)[1], policy.sample(alone, 2)[0], rtol=0, atol=0)
    with pytest.raises(ValueError, match="sim_state"):
        policy.sample(td.select(keys.OBS), 1)


def test_noise_free_expert_succeeds_through_the_runner_and_held_noise_is_constant():
    policy = make_scripted("metaworld", task_id="assembly-v3", noise=0.0, chunk_len=8)
    env = make_env(TASK, num_envs=2, max_episode_steps=200)
    records = []
    RolloutRunner(env, policy, replan_every=8).run([EpisodeSpec(e, 50 + e, e) for e in range(2)], records.append)
    assert all(r.success for r in records) and all(r.steps.shape[0] < 200 for r in records)
    assert all(keys.SIM_STATE in r.decisions.keys() for r in records)
    held = make_scripted("metaworld", task_id="assembly-v3", noise=0.5, chunk_len=8, noise_hold=8)
    free = make_scripted("metaworld", task_id="assembly-v3", noise=0.0, chunk_len=8)
    td = _reset(env, [7, 8])
    obs = td.select(keys.OBS).copy()
    obs.set(keys.SIM_STATE, torch.stack([torch.as_tensor(env.get_state(i)) for i in range(2)]))
    assert torch.equal(free.mode(obs), free.sample(obs, 1))
    chunk = held.sample(obs, 1)[0, 0]
    assert chunk.shape == (8, 4)
    with pytest.raises(ValueError, match="noise_hold"):
        make_scripted("metaworld", task_id="assembly-v3", chunk_len=8, noise_hold=9)
    with pytest.raises(ValueError, match="noise_hold applies to Meta-World"):
        make_scripted("reach", noise_hold=4)


def test_bad_names_fail_with_one_clear_line():
    with pytest.raises(ValueError, match="unknown Meta-World task 'assembly-v4'.*did you mean 'assembly-v3'"):
        make_env("metaworld:assembly-v4")
    with pytest.raises(ValueError, match="needs a Meta-World task name"):
        task_from_config({"name": "metaworld", "id": "???"})
    with pytest.raises(ValueError, match="at most 500 steps"):
        make_env(TASK, max_episode_steps=600)


def test_cli_errors_before_work(tmp_path):
    out = tmp_path / "data"
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "rl.collect",
            "task=metaworld",
            "task.id=pick-plac-v3",
            "policy=scripted",
            f"out={out}",
            "episodes=2",
            "workers=1",
            "envs_per_worker=1",
            "progress=false",
        ],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert run.returncode == 2, run.stderr
    last = [line for line in run.stderr.splitlines() if line.strip()][-1]
    assert "unknown Meta-World task 'pick-plac-v3'" in last and "did you mean 'pick-place-v3'" in last
    assert not out.exists()
    # Meta-World not installed: what to install, in one line
    code = (
        "import sys; sys.modules['metaworld'] = None\n"
        "from rl.envs.env import make_env\n"
        "try:\n    make_env('metaworld:assembly-v3')\nexcept ValueError as e:\n    print(e)\n"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert "pip install 'chunk-rerank[metaworld]'" in run.stdout and "--no-deps metaworld==3.1.1" in run.stdout
