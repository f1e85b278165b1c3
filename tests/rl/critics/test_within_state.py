"""The within-state ranking estimate: branched truth at held-out states, figures, and the warning."""

import math

import numpy as np
import pytest
import torch

from rl.critics.fit import train_critic_from_config
from rl.critics.within_state import (
    WithinStateConfig,
    better_than_random,
    estimate,
    ranking_figures,
    summary,
    truth_matrix,
    verdict,
)
from rl.data.collection import collect
from rl.data.dataset import EpisodeDataset


class GivenScores:
    """A critic whose scores are given: ``score(states, cands)`` returns ``pred`` as is."""

    def __init__(self, pred):
        self.pred = torch.as_tensor(pred, dtype=torch.float32)

    def score(self, obs, chunks):
        return self.pred.clone(), torch.zeros_like(self.pred)


def _truth(m=30, n=8, seed=0):
    return np.random.default_rng(seed).normal(size=(m, n))


def test_a_critic_that_knows_the_truth_is_better_than_random_and_one_that_inverts_it_is_warned_about():
    truth = _truth()
    good = ranking_figures(GivenScores(truth), None, torch.zeros(30, 8, 1, 1), truth)
    assert good["regret_ratio"] == 0.0 and good["within_state_spearman"] == pytest.approx(1.0)
    assert better_than_random(good) is True and verdict(good) is None
    bad = ranking_figures(GivenScores(-truth), None, torch.zeros(30, 8, 1, 1), truth)
    assert bad["regret_ratio"] > 1.0 and better_than_random(bad) is False
    line = verdict(bad, who="critic mc")
    assert line.startswith("WARNING: critic mc does not rank candidates at one state better than random") and "\n" not in line
    # no informative state: said, not scored
    flat = np.zeros((5, 4))
    none = ranking_figures(GivenScores(flat), None, torch.zeros(5, 4, 1, 1), flat)
    assert none["informative_states"] == 0 and better_than_random(none) is None and "could not be measured" in verdict(none)


def test_the_spearman_interval_decides_and_a_regret_ratio_above_one_vetoes():
    from rl.critics.within_state import trusted

    def figs(rho_ci, rr, rr_ci=(0.5, 1.2)):
        return {
            "informative_states": 40,
            "within_state_spearman": sum(rho_ci) / 2,
            "within_state_spearman_ci": list(rho_ci),
            "regret_ratio": rr,
            "regret_ratio_ci": list(rr_ci),
        }

    assert better_than_random(figs((0.16, 0.35), 0.81, (0.62, 1.05))) is True  # ordering shown, pick no worse: trusted
    assert better_than_random(figs((0.02, 0.35), 1.43, (0.78, 2.07))) is False  # ordering, but the pick worse than random
    assert better_than_random(figs((-0.11, 0.40), 0.60, (0.30, 0.90))) is False  # ordering not shown
    assert "regret ratio 1.43" in verdict(figs((0.02, 0.35), 1.43, (0.78, 2.07)))

    class Critic:
        within_state = None

    c = Critic()
    assert trusted(c)
    # a checkpoint saved under an earlier rule is judged by the figures it saved
    c.within_state = {**figs((0.16, 0.35), 0.81, (0.62, 1.05)), "better_than_random": False}
    assert trusted(c)
    c.within_state = {**figs((-0.05, 0.24), 0.74, (0.47, 1.24)), "better_than_random": True}
    assert not trusted(c)


def test_truth_is_the_mean_of_each_candidates_rollouts():
    returns = {0: 1.0, 1: 3.0, 2: 5.0, 3: 7.0}  # state 0: candidate 0 -> (1, 3), candidate 1 -> (5, 7)
    assert truth_matrix(returns, 1, 2, 2).tolist() == [[2.0, 6.0]]
    assert math.isnan(truth_matrix({0: 1.0}, 1, 2, 1)[0, 1])


@pytest.fixture(scope="module")
def lift_critic(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ws")
    data = collect(
        {
            "task": {"name": "lift_cube"},
            "policy": {"name": "scripted", "task_name": "lift_cube", "noise": 1.0, "chunk_len": 16},
            "episodes": 40,
            "workers": 1,
            "envs_per_worker": 40,
            "variant_set": "seen",
            "out": str(tmp / "data"),
            "seed": 0,
            "gamma": 0.99,
            "replan_every": 8,
            "shard_episodes": 20,
            "progress": False,
        }
    )
    path, metrics = train_critic_from_config(
        {
            "critic": {"name": "mc", "hidden_sizes": [32], "ensemble_size": 2, "epochs": 2},
            "dataset": str(data),
            "split_by": "episode",
            "val_fraction": 0.5,
            "logger": "none",
            "progress": False,
            "torch_threads": 1,
            "out": str(tmp / "critic"),
            "within_state": {"states": 3, "n": 4, "rollouts": 1},
        }
    )
    return data, path, metrics


def test_train_critic_reports_the_estimate_on_held_out_states(lift_critic):
    data, path, metrics = lift_critic
    ws = metrics["within_state"]
    assert (ws["states"], ws["n"], ws["rollouts"]) == (3, 4, 1) and ws["states_branched"] == 3
    assert ws["examined_states"] >= 3 and ws["informative_states"] + ws["constant_truth_states"] == 3
    for key in ("within_state_spearman", "top1_agreement", "regret_ratio"):
        if ws["informative_states"]:
            lo, hi = ws[key + "_ci"]
            assert lo <= ws[key] <= hi
    # the estimate is a pure function of the data, the critic and the seed: the same in a second call
    from rl.critics import load

    ds = EpisodeDataset.open(data)
    critic = load(path)
    again = estimate(critic, ds, metrics["val_episodes"], WithinStateConfig(states=3, n=4, rollouts=1), seed=0)
    assert {k: again[k] for k in ws} == ws
    # the checkpoint carries the estimate's summary, which the safe selector reads
    assert critic.within_state == summary(ws) and critic.within_state["better_than_random"] in (True, False, None)


def test_a_dataset_without_simulator_states_is_skipped_with_its_reason(tmp_path):
    from stable_baselines3 import PPO

    PPO("MlpPolicy", "Pendulum-v1", n_steps=64, batch_size=32, seed=0, device="cpu", policy_kwargs={"net_arch": [8]}).save(
        tmp_path / "ppo.zip"
    )
    data = collect(
        {
            "task": {"name": "gym", "id": "Pendulum-v1", "max_episode_steps": 20},
            "policy": {"name": "sb3", "path": str(tmp_path / "ppo.zip")},
            "episodes": 4,
            "workers": 1,
            "envs_per_worker": 4,
            "variant_set": "seen",
            "out": str(tmp_path / "data"),
            "seed": 0,
            "gamma": 0.99,
            "replan_every": 8,
            "shard_episodes": 4,
            "progress": False,
        }
    )
    out = estimate(GivenScores(np.zeros((1, 1))), EpisodeDataset.open(data), [0, 1], WithinStateConfig(states=2, n=2))
    assert "no simulator states" in out["skipped"]


def test_common_noise_gives_a_states_candidates_the_same_continuation_noise(tmp_path):
    """With ``common_noise`` two identical candidates at one state have bit-identical rollouts (the
    base's continuation draws depend on the state and replicate alone), while replicates still
    differ; with independent noise the identical candidates' rollouts differ."""
    from stable_baselines3 import PPO

    from rl import keys
    from rl.critics.within_state import branch_specs
    from rl.data.rollout import EpisodeSpec, RolloutRunner
    from rl.envs.env import make_env
    from rl.policies.loading import build_policy

    PPO("MlpPolicy", "Reacher-v5", n_steps=64, batch_size=32, seed=0, device="cpu", policy_kwargs={"net_arch": [8]}).save(
        tmp_path / "ppo.zip"
    )
    policy = build_policy({"name": "sb3", "path": str(tmp_path / "ppo.zip")}, seed=0)
    first = []
    RolloutRunner(make_env("gym:Reacher-v5", num_envs=1), policy, replan_every=1).run(
        [EpisodeSpec(episode=0, variant=0, seed=3)], first.append
    )
    dec = first[0].decisions[30:31]  # one state, 20 steps before the time limit
    chunk = dec[keys.CHUNK][0]
    cands = torch.stack([chunk, chunk, -chunk])[None]  # [1, 3, T, D]: candidates 0 and 1 identical

    def returns(common: bool) -> dict[int, float]:
        specs = branch_specs(dec, cands, rollouts=2, common_noise=common)
        runner = RolloutRunner(
            make_env("gym:Reacher-v5", num_envs=3), policy, replan_every=1, record_sim_state=False, noise_seed=11
        )
        return {rec.episode: rec.episode_return for rec in runner.episodes([EpisodeSpec(**s) for s in specs])}

    shared = returns(True)  # episode (c * 2 + r): candidate c, replicate r
    assert shared[0] == shared[2] and shared[1] == shared[3]  # identical candidates, same noise: same return
    assert shared[0] != shared[1]  # the replicates draw different noise
    assert shared[4] != shared[0]  # another candidate, another return
    apart = returns(False)
    assert apart[0] != apart[2]  # independent noise: identical candidates' rollouts differ


def test_a_trained_critic_is_estimated_again_on_another_budget_without_retraining(lift_critic, tmp_path, capsys):
    import importlib.util
    import json
    import shutil
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "estimate_within_state", Path(__file__).parents[3] / "tools" / "estimate_within_state.py"
    )
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    data, path, metrics = lift_critic
    run = tmp_path / "run"
    shutil.copytree(path.parent, run)
    assert tool.main([str(run), "--states", "2", "--n", "4", "--rollouts", "2", "--common-noise", "--write"]) == 0
    out = capsys.readouterr().out
    assert "2 rollouts each, common noise" in out or "no informative state among 2 branched" in out
    from rl.critics import load

    saved = json.loads((run / "metrics.json").read_text())
    assert saved["within_state"]["common_noise"] is True and saved["within_state"]["rollouts"] == 2
    assert saved["within_state_previous"]["rollouts"] == 1
    assert load(run / "critic.pt").within_state == summary(saved["within_state"])
    # a folder that is not a training run, and data that is not the critic's: one line each
    assert tool.main([str(tmp_path), "--states", "2"]) == 2
    assert "not found: pass a rerank-train-critic out= folder" in capsys.readouterr().err
