"""An SB3 agent on a gymnasium env: collected like a robot task, reranked by a critic of its own rollouts.

PPO on Pendulum-v1 for 2k steps -> ``rl.data.collection.collect`` (task gym) -> MC critic -> RerankedPolicy
in the RolloutRunner, in rerank-collect, and through ``predict`` in a plain gymnasium loop.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch

from rl import keys
from rl.data.collection import collect
from rl.data.rollout import episode_spec
from rl.critics import load as load_critic
from rl.critics import train_critic
from rl.data import EpisodeDataset
from rl.data.returns import discounted_return_to_go
from rl.data.rollout import EpisodeSpec, RolloutRunner
from rl.envs.env import make_env
from rl.policies.sb3 import SB3ChunkPolicy
from rerank.policy import RerankedPolicy

ENV_ID = "Pendulum-v1"
GAMMA = 0.99
EPISODES = 6
HORIZON = 200  # Pendulum's TimeLimit


def _collect_cfg(out, policy, episodes=EPISODES, **task):
    return {
        "task": {"name": "gym", "id": ENV_ID, **task},
        "policy": policy,
        "episodes": episodes,
        "workers": 1,
        "envs_per_worker": 3,
        "variant_set": "seen",
        "out": str(out),
        "seed": 0,
        "gamma": GAMMA,
        "replan_every": 8,  # the collect.yaml default: gym tasks replan every step regardless
        "shard_episodes": 3,
        "progress": False,
    }


@pytest.fixture(scope="module")
def ppo_zip(tmp_path_factory):
    from stable_baselines3 import PPO

    model = PPO(
        "MlpPolicy", ENV_ID, n_steps=512, batch_size=128, n_epochs=2, seed=0, device="cpu", policy_kwargs={"net_arch": [32, 32]}
    )
    model.learn(2048)
    path = tmp_path_factory.mktemp("sb3") / "ppo.zip"
    model.save(path)
    return path


@pytest.fixture(scope="module")
def dataset(ppo_zip, tmp_path_factory):
    out = collect(_collect_cfg(tmp_path_factory.mktemp("data") / "pendulum_ppo", {"name": "sb3", "path": str(ppo_zip)}))
    return EpisodeDataset.open(out)


@pytest.fixture(scope="module")
def critic_path(dataset, tmp_path_factory):
    split = dataset.split(by="episode", val_fraction=0.34)
    cfg = {"name": "mc", "hidden_sizes": [32, 32], "ensemble_size": 2, "epochs": 2, "batch_size": 128, "device": "cpu"}
    critic, metrics = train_critic(cfg, split.train, split.val, progress=False, task=dataset.task)
    assert metrics["epochs"] == 2 and np.isfinite(metrics["val_loss"])
    return critic.save(tmp_path_factory.mktemp("critic") / "critic.pt", dataset_hash=dataset.hash)


def _reranked(ppo_zip, critic, n=8):
    return RerankedPolicy(SB3ChunkPolicy.load(ppo_zip), critic, n=n)


def test_collected_gym_dataset(dataset):
    m = dataset.manifest
    assert m["task"] == f"gym:{ENV_ID}" and m["task_config"]["id"] == ENV_ID
    assert m["chunk_len"] == 1 and m["replan_every"] == 1 and m["variant_ids"] == [0]
    assert m["state_layout"] == [["observation", 3]] and m["episodes"] == EPISODES
    steps, dec = dataset.steps(), dataset.decisions()
    assert steps.shape[0] == dec.shape[0] == EPISODES * HORIZON
    assert dec[keys.CHUNK].shape == (EPISODES * HORIZON, 1, 1) and (dec[keys.EXEC_LEN] == 1).all()
    assert (dec[keys.CHUNK].abs() <= 2.0).all() and "sim_state" not in dec.keys()
    for ep in range(EPISODES):
        rows = steps[steps[keys.EPISODE] == ep]
        rows = rows[torch.argsort(rows[keys.STEP])]
        rewards = rows["next", "reward"].reshape(-1)
        assert rows.shape[0] == HORIZON and bool(rows["next", "truncated"][-1])
        assert (rewards <= 0).all() and float(rewards.sum()) < 0  # Pendulum: -(angle^2 + ...) per step
        torch.testing.assert_close(rows[keys.RETURN_TO_GO], discounted_return_to_go(rewards, GAMMA))
        # episode e starts where gymnasium's reset with the episode's fixed seed starts
        first, _ = gym.make(ENV_ID).reset(seed=episode_spec(m["task"], "seen", 0, ep).seed)
        d0 = dec[(dec[keys.EPISODE] == ep) & (dec[keys.DECISION_T] == 0)]
        torch.testing.assert_close(d0[keys.STATE][0], torch.as_tensor(first))
        assert float(d0[keys.RETURN_TO_GO][0]) == pytest.approx(float(rows[keys.RETURN_TO_GO][0]))


def test_reranked_sb3_runs_in_rollouts(ppo_zip, critic_path):
    policy = _reranked(
        ppo_zip, load_critic(critic_path, {"task": f"gym:{ENV_ID}", "state_dim": 3, "chunk_len": 1, "action_dim": 1})
    )
    records = []
    RolloutRunner(make_env(f"gym:{ENV_ID}", num_envs=2), policy, replan_every=1, gamma=GAMMA).run(
        [EpisodeSpec(episode=e, variant=0, seed=500 + e) for e in range(2)], records.append
    )
    assert len(records) == 2
    for rec in records:
        chunk = rec.decisions[keys.CHUNK]
        assert chunk.shape == (HORIZON, 1, 1) and torch.isfinite(chunk).all() and (chunk.abs() <= 2.0).all()
        info = rec.decisions["info"]
        assert info["candidate_mean"].shape == (HORIZON, 8) and not info["fallback"].any()
        assert np.isfinite(rec.episode_return)


def test_reranked_sb3_through_rerank_collect(ppo_zip, critic_path, tmp_path):
    policy = {
        "name": "reranked",
        "_target_": "rerank.policy.build_reranked",
        "_recursive_": False,
        "base": {"name": "sb3", "path": str(ppo_zip)},
        "critic_path": str(critic_path),
        "n": 4,
        "chunk_len": 16,
    }
    ds = EpisodeDataset.open(collect(_collect_cfg(tmp_path / "reranked", policy, episodes=2, max_episode_steps=30)))
    assert ds.manifest["chunk_len"] == 1 and ds.num_episodes == 2
    dec = ds.decisions()
    assert dec.shape[0] == 60 and dec["info", "candidate_mean"].shape == (60, 4)


def test_predict_in_a_plain_gymnasium_loop(ppo_zip, critic_path):
    policy = _reranked(ppo_zip, load_critic(critic_path))
    env = gym.make(ENV_ID)
    obs, _ = env.reset(seed=0)
    steps, total = 0, 0.0
    while True:
        action, state = policy.predict(obs, deterministic=True)
        assert state is None and action.shape == env.action_space.shape and action.dtype == np.float32
        assert np.isfinite(action).all() and env.action_space.contains(action)
        obs, reward, terminated, truncated, _ = env.step(action)
        steps, total = steps + 1, total + reward
        if terminated or truncated:
            break
    assert steps == HORIZON and np.isfinite(total)
    batch, _ = policy.predict(np.stack([obs, obs, obs]))
    assert batch.shape == (3, 1) and np.isfinite(batch).all()


class PrefersAction:
    """Scores chunks by closeness of their first action to ``target``; remembers the candidates."""

    state_dim = 3

    def __init__(self, target: float):
        self.target, self.candidates = target, None

    def score(self, obs, chunks):
        self.candidates = chunks.clone()
        mean = -((chunks[..., 0, :] - self.target) ** 2).sum(-1)
        return mean, torch.zeros_like(mean)


def test_predict_returns_the_candidate_the_critic_prefers(ppo_zip):
    critic = PrefersAction(target=0.5)
    policy = _reranked(ppo_zip, critic, n=8)
    env = gym.make(ENV_ID)
    obs, _ = env.reset(seed=1)
    for _ in range(5):
        action, _ = policy.predict(obs)
        cands = critic.candidates[0, :, 0, :]  # [N, A] of this decision
        assert cands.shape == (8, 1)
        best = cands[torch.argmin((cands - 0.5).abs().sum(-1))]
        assert torch.allclose(torch.as_tensor(action), best), "predict must return the critic's pick among the candidates"
        assert (cands == torch.as_tensor(action)).all(-1).any()
        obs, *_ = env.step(action)


def test_rerank_collect_cli_on_a_gym_env(ppo_zip, tmp_path):
    out = tmp_path / "pendulum_ppo"
    cmd = [
        sys.executable,
        "-m",
        "rl.collect",
        "task=gym",
        f"task.id={ENV_ID}",
        "policy=sb3",
        f"policy.path={ppo_zip}",
        "episodes=2",
        "workers=1",
        "envs_per_worker=2",
        "task.max_episode_steps=20",
        f"out={out}",
        "progress=false",
        f"hydra.run.dir={tmp_path / 'hydra'}",
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    assert r.returncode == 0, r.stdout + r.stderr
    ds = EpisodeDataset.open(out)
    assert ds.task == f"gym:{ENV_ID}" and ds.num_episodes == 2 and ds.steps().shape[0] == 40


@pytest.fixture(scope="module")
def sac_zip(tmp_path_factory):
    from stable_baselines3 import SAC

    model = SAC(
        "MlpPolicy", ENV_ID, learning_starts=100, batch_size=64, seed=0, device="cpu", policy_kwargs={"net_arch": [32, 32]}
    )
    model.learn(400)
    path = tmp_path_factory.mktemp("sac") / "sac.zip"
    model.save(path)
    return path


def test_a_stable_baselines3_model_is_a_base_as_it_is(ppo_zip, critic_path):
    from stable_baselines3 import PPO

    policy = RerankedPolicy(PPO.load(ppo_zip, device="cpu"), load_critic(critic_path), n=4)
    obs = make_env(f"gym:{ENV_ID}", num_envs=3).reset()
    assert policy.sample(obs, 2).shape == (3, 2, 1, 1) and policy.chunk_len == 1


def test_the_agents_own_q_networks_score_and_the_mode_joins_the_candidates(sac_zip):
    from stable_baselines3 import SAC

    from rl.critics.sb3_q import SB3QCritic
    from rl.policies.loading import build_policy

    sac = SAC.load(sac_zip, device="cpu")
    agent = SB3ChunkPolicy(sac)
    critic = load_critic(str(sac_zip))  # a .zip loads as the agent's Q networks
    assert isinstance(critic, SB3QCritic)
    obs = make_env(f"gym:{ENV_ID}", num_envs=2).reset()
    chunks = agent.sample(obs, 5)
    mean, std = critic.score(obs, chunks)
    x = obs[keys.STATE].repeat_interleave(5, 0)
    scaled = chunks[:, :, 0].reshape(10, 1) / 2.0  # Pendulum's Box is [-2, 2]
    with torch.no_grad():
        q = torch.cat(sac.policy.critic(x, scaled), -1)
    torch.testing.assert_close(mean, q.min(-1).values.reshape(2, 5))
    torch.testing.assert_close(std, (0.5 * (q.max(-1).values - q.min(-1).values)).reshape(2, 5))
    # the deterministic arm is SB3's predict(deterministic=True)
    mode = build_policy({"name": "sb3", "path": str(sac_zip)}, seed=0, deterministic=True)
    predicted, _ = sac.predict(obs[keys.STATE].numpy(), deterministic=True)
    torch.testing.assert_close(mode.sample(obs, 3)[:, 0, 0], torch.as_tensor(predicted), rtol=1e-5, atol=1e-5)
    assert torch.equal(mode.sample(obs, 3)[:, 0], mode.sample(obs, 3)[:, 2])

    class PreferMode:  # scores a candidate by its closeness to the agent's mode
        def score(self, o, c):
            m = agent.mode(o)
            return -(c - m).abs().sum((-1, -2)), torch.zeros(c.shape[:2])

    with_mode = RerankedPolicy(agent, PreferMode(), n=4, include_mode=True)
    picked = with_mode.sample(obs, 1)
    assert torch.equal(picked[:, 0], agent.mode(obs)[:, 0]) and with_mode.last_decision_info["candidate_mean"].shape == (2, 5)
    assert int(with_mode.last_decision_info["chosen_index"][0]) == 0  # the mode is candidate 0

    class PreferLast:  # the last candidate better by 2, each score +- 0.7: 1.4 disagreements about the difference
        def score(self, o, c):
            mean = torch.zeros(c.shape[:2])
            mean[:, -1] = 2.0
            return mean, torch.full(c.shape[:2], 0.7)

    # safe overrules a draw at kappa 1, and the mode only past mode_kappa (4) disagreements
    drawn = RerankedPolicy(agent, PreferLast(), n=4)
    drawn.sample(obs, 1)
    assert drawn.last_decision_info["chosen_index"].tolist() == [3, 3]
    moded = RerankedPolicy(agent, PreferLast(), n=4, include_mode=True)
    moded.sample(obs, 1)
    assert moded.last_decision_info["chosen_index"].tolist() == [0, 0] and moded.last_decision_info["kept_base"].all()
    own = RerankedPolicy(agent, SB3QCritic(agent), n=8)
    assert own.sample(obs, 1).shape == (2, 1, 1, 1)


# ----------------------------------------------------------------------------- branched evaluation of a MuJoCo gym env
REACHER = "Reacher-v5"
REACHER_STEPS = 20  # a shorter TimeLimit than Reacher's 50: a toy run


def test_branched_evaluation_restores_mujoco_gym_states(tmp_path):
    """SAC on Reacher-v5 -> collected episodes record sim_state -> MC critic -> rerank-eval with the
    branched mode: its candidates are rolled out from restored Reacher states."""
    from stable_baselines3 import SAC

    from rl.cli import compose
    from rerank.evaluate import evaluate

    sac = SAC(
        "MlpPolicy", REACHER, learning_starts=100, batch_size=64, seed=0, device="cpu", policy_kwargs={"net_arch": [16, 16]}
    )
    sac.learn(300)
    sac.save(tmp_path / "sac.zip")
    policy = {"name": "sb3", "path": str(tmp_path / "sac.zip")}
    task = {"name": "gym", "id": REACHER, "max_episode_steps": REACHER_STEPS}
    ds = EpisodeDataset.open(collect({**_collect_cfg(tmp_path / "data", policy, episodes=6), "task": task}))
    dec = ds.decisions()
    assert dec["sim_state"].shape[0] == 6 * REACHER_STEPS and dec["sim_state"].dtype == torch.float64
    split = ds.split(by="episode", val_fraction=0.34)
    cfg = {"name": "mc", "hidden_sizes": [16, 16], "ensemble_size": 2, "epochs": 2, "batch_size": 64, "device": "cpu"}
    critic, _ = train_critic(cfg, split.train, split.val, progress=False, task=ds.task)
    critic_path = critic.save(tmp_path / "critic" / "critic.pt", dataset_hash=ds.hash)

    out = tmp_path / "eval"
    cfg = compose(
        "evaluate",
        overrides=[
            "task=gym",
            f"task.id={REACHER}",
            f"task.max_episode_steps={REACHER_STEPS}",
            "policy=sb3",
            f"policy.path={tmp_path / 'sac.zip'}",
            f"critic_path={critic_path}",
            "episodes=2",
            "n=[2]",
            "oracle_samples=1",
            "modes=[online,offline,branched]",
            "branched.states=3",
            "branched.n=4",
            "branched.rollouts=1",
            "workers=1",
            "envs_per_worker=4",
            f"out={out}",
            "progress=false",
        ],
    )
    evaluate(cfg)
    report = json.loads((out / "report.json").read_text())
    assert report["online"]["pairing"]["paired"] and report["online"]["pairing"]["jobs"] == 3  # physics digests agree
    br = report["branched"]
    assert br["states"] == 3 and br["n"] == 4 and {"informative_states", "within_state_spearman"} <= set(br)
    assert br["informative_states"] + br["constant_truth_states"] == 3 and br["examined_states"] >= 3
    branch_rows = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert sum(r["key"] == "branch" for r in branch_rows) == 3 * 4
