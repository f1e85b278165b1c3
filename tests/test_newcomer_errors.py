"""The mistakes a newcomer makes first get one line that says what was wrong and what is right."""

import subprocess
import sys

import numpy as np
import pytest
import torch

from rl import keys
from rl.envs.env import make_env
from rl.policies.scripted import make_scripted
from rerank.policy import RerankedPolicy
from rerank.random_critic import RandomCritic


def _cli(*args):
    r = subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, timeout=120)
    return r.returncode, [line for line in r.stderr.strip().splitlines() if line.strip()]


def test_a_missing_dataset_is_one_line_before_any_work(tmp_path):
    code, err = _cli("rl.train", "critic=mc", f"dataset={tmp_path}/nowhere", f"hydra.run.dir={tmp_path}/h")
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith("rerank-train-critic: error:") and "not a chunk-rerank dataset" in err[0] and "rerank-collect" in err[0]


def test_a_misspelt_choice_names_the_valid_ones(tmp_path):
    code, err = _cli("rl.train", "critic=mc", "dataset=x", "critic.loss=hl_guass", f"hydra.run.dir={tmp_path}/h")
    assert code != 0 and any("expected one of [mse, hl_gauss]" in line for line in err), err


def test_numpy_where_a_tensordict_is_expected():
    obs = make_env("lift_cube", num_envs=2).reset()
    array = obs[keys.STATE].numpy()
    for policy in (make_scripted("lift_cube"), RerankedPolicy(make_scripted("lift_cube"), RandomCritic(0), n=2)):
        with pytest.raises(TypeError, match=r"TensorDict observation.*numpy\.ndarray.*torch\.as_tensor"):
            policy.sample(array, 1)


def test_numpy_chunks_for_a_critic(tmp_path):
    from rl.critics import MCConfig
    from rl.policies.layout import ObsLayout
    from rl.critics.train import build_critic

    obs = make_env("reach", num_envs=2).reset()
    layout = ObsLayout(task="reach", state_dim=obs[keys.STATE].shape[-1], chunk_len=16, action_dim=16, has_pose=True,
                       has_joints=True)
    critic = build_critic(MCConfig(ensemble_size=1, hidden_sizes=[8]), layout)
    with pytest.raises(TypeError, match=r"torch\.Tensor \[B, n, 16, 16\].*numpy\.ndarray"):
        critic.score(obs, np.zeros((2, 3, 16, 16), np.float32))
    assert critic.score(obs, torch.zeros(2, 3, 16, 16))[0].shape == (2, 3)
