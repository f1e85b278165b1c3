"""GymTaskEnv: any gymnasium id as a batched task env (torchrl GymEnv slots), and its rollouts."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from rl import keys
from rl.data.returns import discounted_return_to_go
from rl.data.rollout import EpisodeSpec, RolloutRunner, state_digest
from rl.envs.env import make_env
from rl.envs.gym_env import GymTaskEnv, gym_supports_state, prepare_config, task_key
from rl.envs.registry import task_class

GAMMA = 0.99


class _Line(gym.Env):
    """x += a; terminates at x >= 1 (reward 1). ``report``: info["is_success"] is always False."""

    observation_space = spaces.Box(-10.0, 10.0, (2,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self, report: bool = False):
        self.report = report

    def _obs(self):
        return np.array([self.x, 0.0], np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = float(self.np_random.uniform(-0.5, 0.5))
        return self._obs(), ({"is_success": False} if self.report else {})

    def step(self, action):
        self.x += float(action[0])
        term = self.x >= 1.0
        return self._obs(), float(term), term, False, ({"is_success": False} if self.report else {})


for _id, _kw in (("RerankTestLine-v0", {}), ("RerankTestLineInfo-v0", {"report": True})):
    if _id not in gym.registry:
        gym.register(_id, entry_point=_Line, max_episode_steps=10, kwargs=_kw)


class UniformBox:
    """A chunk policy of length 1 drawing uniform actions in [low, high]."""

    chunk_len = 1

    def __init__(self, low: float, high: float, action_dim: int = 1):
        self.low, self.high, self.action_dim = low, high, action_dim

    def reset(self, batch_size):
        pass

    def sample(self, obs, n):
        b = obs.batch_size[0]
        return self.low + (self.high - self.low) * torch.rand(b, n, 1, self.action_dim)


def _step(env, action):
    td = env.observation()
    td["action"] = torch.as_tensor(action, dtype=torch.float32)
    return env.step(td)["next"]


def test_specs_hold():
    check_env_specs(GymTaskEnv("Pendulum-v1", num_envs=2))


def test_seeded_reset_matches_gymnasium_and_partial_reset_keeps_the_other_slots():
    env = GymTaskEnv("Pendulum-v1", num_envs=2)
    env.reset(TensorDict({"reset_seed": torch.tensor([3, 4])}, [2]))
    first = env.observation()[keys.STATE].clone()
    for i, seed in enumerate((3, 4)):
        ref, _ = gym.make("Pendulum-v1").reset(seed=seed)
        torch.testing.assert_close(first[i], torch.as_tensor(ref))
    assert first.dtype == torch.float32 and first.shape == (2, 3)
    _step(env, torch.zeros(2, 1))
    moved = env.observation()[keys.STATE].clone()
    env.reset(TensorDict({"_reset": torch.tensor([[True], [False]]), "reset_seed": torch.tensor([3, 0])}, [2]))
    again = env.observation()[keys.STATE]
    torch.testing.assert_close(again[0], first[0])
    torch.testing.assert_close(again[1], moved[1])
    assert env.max_steps == 200 and [v.id for v in env.variants] == [0]
    assert [v.id for v in GymTaskEnv("Pendulum-v1", variant_set="unseen").variants] == [0]


def test_success_needs_a_signal_and_finished_slots_hold():
    env = GymTaskEnv("RerankTestLine-v0", num_envs=2, success="terminated")
    assert env.task.has_success
    env.reset(TensorDict({"reset_seed": torch.tensor([0, 1])}, [2]))
    nxt = _step(env, [[1.0], [0.0]])
    nxt = _step(env, [[1.0], [0.0]])  # slot 0: x >= 1 after two +1 steps at most
    assert bool(nxt["terminated"][0]) and bool(nxt["success"][0]) and bool(nxt["done"][0])
    assert not bool(nxt["done"][1])
    held = nxt[keys.STATE][0].clone()
    for _ in range(8):  # slot 1 reaches its TimeLimit (10 steps) without terminating; slot 0 holds
        nxt = _step(env, [[1.0], [0.0]])
        assert float(nxt["reward"][0]) == 0.0
        torch.testing.assert_close(nxt[keys.STATE][0], held)
    assert bool(nxt["truncated"][1]) and not bool(nxt["terminated"][1]) and not bool(nxt["success"][1])

    # by default an env that reports no info["is_success"] has no success signal at all: a
    # termination is not a success (Hopper terminates by falling)
    silent = GymTaskEnv("RerankTestLine-v0", num_envs=1)
    assert not silent.task.has_success and silent.task.success_rule == "none"
    silent.reset(TensorDict({"reset_seed": torch.tensor([0])}, [1]))
    nxt = _step(silent, [[1.0]])
    nxt = _step(silent, [[1.0]])
    assert bool(nxt["terminated"][0]) and not bool(nxt["success"][0])

    info_env = GymTaskEnv("RerankTestLineInfo-v0", num_envs=1)
    assert info_env.task.has_success and info_env.task.success_rule == "info"
    info_env.reset(TensorDict({"reset_seed": torch.tensor([0])}, [1]))
    nxt = _step(info_env, [[1.0]])
    nxt = _step(info_env, [[1.0]])
    assert bool(nxt["terminated"][0]) and not bool(nxt["success"][0]), "info['is_success'] overrides termination"
    with pytest.raises(ValueError, match="is_success"):
        GymTaskEnv("RerankTestLine-v0", success="info")
    with pytest.raises(ValueError, match="auto"):
        GymTaskEnv("RerankTestLine-v0", success="sometimes")


def test_actions_are_clipped_to_the_box_and_nan_is_refused():
    env = GymTaskEnv("RerankTestLine-v0", num_envs=1)
    env.reset(TensorDict({"reset_seed": torch.tensor([0])}, [1]))
    x0 = float(env.observation()[keys.STATE][0, 0])
    nxt = _step(env, [[5.0]])
    assert float(nxt[keys.STATE][0, 0]) == pytest.approx(x0 + 1.0, abs=1e-6)
    with pytest.raises(ValueError, match="NaN"):
        _step(env, [[float("nan")]])
    with pytest.raises(ValueError, match=r"\[1, 1\]"):
        _step(env, [[1.0, 1.0]])


def test_rollouts_record_state_only_rows_that_replay_exactly_in_gymnasium():
    env = make_env("gym:Pendulum-v1", num_envs=2, max_episode_steps=15)
    assert isinstance(env, GymTaskEnv)
    records = []
    specs = [EpisodeSpec(episode=e, variant=0, seed=100 + e) for e in range(3)]
    RolloutRunner(env, UniformBox(-2.0, 2.0), replan_every=1, gamma=GAMMA).run(specs, records.append)
    assert sorted(r.episode for r in records) == [0, 1, 2]
    for rec in records:
        steps, dec = rec.steps, rec.decisions
        assert steps.shape == (15,) and dec.shape == (15,)
        assert set(steps[keys.OBS].keys()) == {"state"} and set(dec[keys.OBS].keys()) == {"state"}
        assert dec[keys.CHUNK].shape == (15, 1, 1) and (dec[keys.EXEC_LEN] == 1).all()
        assert "sim_state" not in dec.keys()
        assert bool(steps["next", "truncated"][-1]) and not steps["next", "done"][:-1].any()
        rewards = steps["next", "reward"].reshape(-1)
        torch.testing.assert_close(dec[keys.RETURN_TO_GO], discounted_return_to_go(rewards, GAMMA))
        torch.testing.assert_close(steps[keys.ACTION], dec[keys.CHUNK][:, 0])
        # the same seed and actions in a plain gymnasium env give the same observations and rewards
        ref = gym.make("Pendulum-v1", max_episode_steps=15)
        obs, _ = ref.reset(seed=100 + rec.episode)
        for t in range(15):
            torch.testing.assert_close(steps[keys.STATE][t], torch.as_tensor(obs))
            obs, r, *_ = ref.step(steps[keys.ACTION][t].numpy())
            assert float(rewards[t]) == pytest.approx(r, abs=1e-4)
            torch.testing.assert_close(steps["next", keys.OBS, "state"][t], torch.as_tensor(obs))


def test_replanning_follows_the_policy():
    env = make_env("gym:Pendulum-v1", num_envs=1)
    with pytest.raises(ValueError, match="exceeds the policy's chunk length 1"):
        RolloutRunner(env, UniformBox(-2.0, 2.0), replan_every=8)
    # an SB3 base acts one step at a time: it replans every step whatever the command line says
    import dataclasses

    from rl.cli import compose
    from rerank.config import RerankedPolicyConfig

    evaluate = ["critic_path=c", "replan_every=8", "modes=[online,branched]"]
    cfg = prepare_config(compose("evaluate", ["task=gym", "task.id=Pendulum-v1", "policy=sb3", "policy.path=ppo.zip", *evaluate]))
    assert cfg.replan_every == 1 and cfg.modes == ["online"]
    pendulum = compose("collect", ["task=gym", "task.id=Pendulum-v1", "replan_every=8"])
    reranked = RerankedPolicyConfig(base={"name": "sb3", "path": "ppo.zip"}, critic_path="c")
    assert prepare_config(dataclasses.replace(pendulum, policy=reranked)).replan_every == 1
    # a MuJoCo env has simulator state: branched evaluation stays; a chunk policy keeps its replanning
    flow = compose(
        "evaluate", ["task=gym", "task.id=Reacher-v5", "policy=flow", "policy.checkpoint=policy.pt", *evaluate, "replan_every=4"]
    )
    cfg = prepare_config(flow)
    assert cfg.replan_every == 4 and cfg.policy == flow.policy and cfg.modes == ["online", "branched"]
    same = compose("collect", ["task=reach"])
    assert prepare_config(same) is same


def test_no_simulator_state():
    env = GymTaskEnv("Pendulum-v1")
    assert env.supports_sim_state is False and not gym_supports_state("Pendulum-v1")
    with pytest.raises(NotImplementedError, match="MuJoCo"):
        env.get_state(0)
    with pytest.raises(NotImplementedError, match="branched"):
        env.set_state(0, np.zeros(3))
    records = []
    RolloutRunner(make_env("gym:Pendulum-v1", num_envs=1, max_episode_steps=3), UniformBox(-2.0, 2.0), replan_every=1).run(
        [EpisodeSpec(episode=0, variant=0, seed=0)], records.append
    )
    assert "sim_state" not in records[0].decisions.keys() and len(records[0].start_digest) == 16  # of the observation


# ----------------------------------------------------------------------------- MuJoCo simulator state
def _random_actions(env, k: int, seed: int) -> list[torch.Tensor]:
    """``k`` uniform actions [1, A] in the env's action Box."""
    g = torch.Generator().manual_seed(seed)
    return [env._low + (env._high - env._low) * torch.rand(1, env.task.action_dim, generator=g) for _ in range(k)]


def _run(env, slot: int, actions: list[torch.Tensor]) -> list[tuple[torch.Tensor, ...]]:
    """Step every slot with ``actions`` (the same action in all slots); slot ``slot``'s observations, rewards and flags."""
    out = []
    for a in actions:
        nxt = _step(env, a.expand(env.num_envs, -1))
        out.append(tuple(nxt[k][slot].clone() for k in (keys.STATE, "reward", "terminated", "truncated", "done")))
    return out


def _assert_same_run(a: list[tuple[torch.Tensor, ...]], b: list[tuple[torch.Tensor, ...]]) -> None:
    assert len(a) == len(b)
    for t, (x, y) in enumerate(zip(a, b)):
        for name, u, v in zip(("observation", "reward", "terminated", "truncated", "done"), x, y):
            assert torch.equal(u, v), f"step {t}: {name} differs after the restore ({u} vs {v})"


@pytest.mark.parametrize("gym_id", ["Reacher-v5", "Hopper-v5"])
def test_a_restored_mujoco_state_continues_bit_for_bit(gym_id):
    env = make_env(f"gym:{gym_id}", num_envs=2)  # the path users take
    assert env.supports_sim_state and gym_supports_state(gym_id)
    env.reset(TensorDict({"reset_seed": torch.tensor([3, 4])}, [2]))
    _run(env, 0, _random_actions(env, 12, seed=0))
    saved = env.get_state(0)
    assert saved.dtype == np.float64 and saved.shape == (env.sim_state_size(0),)
    obs_then = env.observation()[keys.STATE][0].clone()
    ahead = _random_actions(env, 25, seed=1)
    truth = _run(env, 0, ahead)

    env.set_state(1, saved)  # into the other slot
    assert torch.equal(env.observation()[keys.STATE][1], obs_then)
    sim = env.slots[1]._env.unwrapped  # the observation is the env's own, at the restored physics
    assert torch.equal(torch.as_tensor(sim._get_obs(), dtype=torch.float32), obs_then)
    assert np.array_equal(env.get_state(1), saved)
    _assert_same_run(_run(env, 1, ahead), truth)

    fresh = make_env(f"gym:{gym_id}", num_envs=1)  # into a freshly reset env built separately
    fresh.reset(TensorDict({"reset_seed": torch.tensor([99])}, [1]))
    fresh.set_state(0, saved)
    _assert_same_run(_run(fresh, 0, ahead), truth)


def test_a_restored_state_near_the_time_limit_truncates_at_the_same_step():
    env = make_env("gym:Reacher-v5", num_envs=1)
    limit = env.max_steps
    env.reset(TensorDict({"reset_seed": torch.tensor([7])}, [1]))
    _run(env, 0, _random_actions(env, limit - 4, seed=2))
    saved = env.get_state(0)
    assert saved[0] == limit - 4  # the TimeLimit's step count leads the vector
    truth = _run(env, 0, _random_actions(env, 4, seed=3))
    assert [bool(r[3]) for r in truth] == [False, False, False, True]
    fresh = make_env("gym:Reacher-v5", num_envs=1)
    fresh.reset(TensorDict({"reset_seed": torch.tensor([8])}, [1]))
    fresh.set_state(0, saved)
    _assert_same_run(_run(fresh, 0, _random_actions(env, 4, seed=3)), truth)


def test_a_wrong_simulator_state_is_refused_with_a_clear_error():
    env = make_env("gym:Reacher-v5", num_envs=1)
    env.reset(TensorDict({"reset_seed": torch.tensor([0])}, [1]))
    state = env.get_state(0)
    n = env.sim_state_size(0)
    with pytest.raises(ValueError, match=f"vector of {n} values, got shape \\({n - 1},\\)"):
        env.set_state(0, state[:-1])
    hopper = make_env("gym:Hopper-v5", num_envs=1)
    hopper.reset(TensorDict({"reset_seed": torch.tensor([0])}, [1]))
    with pytest.raises(ValueError, match="get_state of a Reacher-v5 env"):
        env.set_state(0, hopper.get_state(0))
    bad = state.copy()
    bad[5] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        env.set_state(0, bad)
    bad = state.copy()
    bad[0] = 2.5
    with pytest.raises(ValueError, match="elapsed step count"):
        env.set_state(0, bad)
    with pytest.raises(RuntimeError, match="never reset"):
        make_env("gym:Reacher-v5", num_envs=1).get_state(0)


class Constant:
    """A chunk policy of length 1 that always acts ``value``."""

    chunk_len = 1

    def __init__(self, value: float, action_dim: int):
        self.value, self.action_dim = value, action_dim

    def reset(self, batch_size):
        pass

    def sample(self, obs, n):
        return torch.full((obs.batch_size[0], n, 1, self.action_dim), self.value)


def test_mujoco_rollouts_record_sim_state_that_branched_specs_resume_and_digest_the_physics():
    env = make_env("gym:Reacher-v5", num_envs=2)
    policy = Constant(0.3, env.task.action_dim)
    records = []
    specs = [EpisodeSpec(episode=e, variant=0, seed=s) for e, s in enumerate((5, 6, 5))]
    RolloutRunner(env, policy, replan_every=1, gamma=GAMMA).run(specs, records.append)
    by_ep = {r.episode: r for r in records}
    dec = by_ep[0].decisions
    assert dec["sim_state"].shape == (env.max_steps, env.sim_state_size(0)) and dec["sim_state"].dtype == torch.float64
    # start digests hash the physics: the same reset seed gives the same digest, in a slot with another history too
    assert by_ep[0].start_digest == by_ep[2].start_digest != by_ep[1].start_digest
    assert by_ep[0].start_digest == state_digest(dec["sim_state"][0].numpy())
    # an episode resumed from decision t's state (as branched evaluation runs it) repeats the rest exactly
    t = 20
    resumed = []
    RolloutRunner(make_env("gym:Reacher-v5", num_envs=1), policy, replan_every=1, gamma=GAMMA).run(
        [EpisodeSpec(episode=9, variant=0, seed=1, state=dec["sim_state"][t].numpy(), first_chunk=dec[keys.CHUNK][t])],
        resumed.append,
    )
    steps, rest = by_ep[0].steps, resumed[0].steps
    assert rest.shape[0] == env.max_steps - t and bool(rest["next", "truncated"][-1])
    assert resumed[0].start_digest == state_digest(dec["sim_state"][t].numpy())
    assert torch.equal(rest[keys.STATE], steps[keys.STATE][t:])
    assert torch.equal(rest["next", "reward"], steps["next", "reward"][t:])


def test_task_names_and_unknown_ids_give_clear_errors(tmp_path):
    assert task_key({"name": "gym", "id": "Pendulum-v1"}) == "gym:Pendulum-v1"
    assert task_key({"name": "reach"}) == "reach"
    task = task_class("gym:Pendulum-v1")
    assert task.max_steps == 200 and task.state_layout == (("observation", 3),) and task.variants("seen")[0].id == 0
    assert isinstance(make_env("gym", gym_id="Pendulum-v1"), GymTaskEnv)
    with pytest.raises(ValueError, match="unknown gymnasium environment id 'NoSuchEnv-v0'"):
        make_env("gym:NoSuchEnv-v0")
    with pytest.raises(ValueError, match="unknown gymnasium environment id"):
        task_class("gym:NoSuchEnv-v0")
    with pytest.raises(ValueError, match="needs a gymnasium environment id"):
        make_env("gym")
    with pytest.raises(ValueError, match="needs a gymnasium environment id"):
        task_key({"name": "gym", "id": "???"})
    with pytest.raises(TypeError, match="only gym tasks"):
        make_env("reach", gym_id="Pendulum-v1")
    with pytest.raises(ValueError, match="Box"):
        GymTaskEnv("CartPole-v1")  # Discrete actions

    from rl.data.collection import collect

    out = tmp_path / "nope"
    with pytest.raises(ValueError, match="unknown gymnasium environment id 'NoSuchEnv-v0'"):
        collect(
            {
                "task": {"name": "gym", "id": "NoSuchEnv-v0"},
                "policy": {"name": "sb3", "path": "x.zip"},
                "out": str(out),
                "variant_set": "seen",
                "episodes": 1,
                "workers": 1,
                "envs_per_worker": 1,
                "seed": 0,
                "gamma": GAMMA,
                "replan_every": 8,
                "shard_episodes": 1,
                "progress": False,
            }
        )
    assert not out.exists(), "the error comes before anything is written"


def test_hydra_task_group_composes_a_gym_task():
    from rl.cli import compose

    cfg = compose("collect", overrides=["task=gym", "task.id=Pendulum-v1", "policy=sb3", "policy.path=ppo.zip"])
    from rl.config import plain

    assert task_key(cfg.task) == "gym:Pendulum-v1"
    assert plain(cfg.policy) == {"name": "sb3", "path": "ppo.zip", "algo": None, "td3_noise_std": 0.1, "device": "cpu"}
    assert prepare_config(cfg).replan_every == 1  # an SB3 agent: one-step chunks
