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
    assert (
        err[0].startswith("rerank-train-critic: error:") and "not a chunk-rerank dataset" in err[0] and "rerank-collect" in err[0]
    )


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
    layout = ObsLayout(
        task="reach", state_dim=obs[keys.STATE].shape[-1], chunk_len=16, action_dim=16, has_pose=True, has_joints=True
    )
    critic = build_critic(MCConfig(ensemble_size=1, hidden_sizes=[8]), layout)
    with pytest.raises(TypeError, match=r"torch\.Tensor \[B, n, 16, 16\].*numpy\.ndarray"):
        critic.score(obs, np.zeros((2, 3, 16, 16), np.float32))
    assert critic.score(obs, torch.zeros(2, 3, 16, 16))[0].shape == (2, 3)


# ----------------------------------------------------------------------------- the front door (issue #30)
def test_a_size_below_one_is_refused_before_any_work(tmp_path):
    out = tmp_path / "data"
    code, err = _cli("rl.collect", "episodes=0", f"out={out}", f"hydra.run.dir={tmp_path}/h")
    assert (code, err) == (2, ["rerank-collect: error: episodes must be >= 1, got 0"])
    assert not out.exists(), "nothing is written for a refused config"


def test_a_zero_candidate_count_is_refused_before_the_base_episodes(tmp_path):
    code, err = _cli("rerank.evaluate", "critic_path=random", "n=[4,0]", f"out={tmp_path}/eval", f"hydra.run.dir={tmp_path}/h")
    assert (code, err) == (2, ["rerank-eval: error: n[1] must be >= 1, got 0"])
    assert not (tmp_path / "eval").exists()


@pytest.mark.parametrize(
    "command,overrides,message",
    [
        ("improve", ["base=b.pt", "critic_path=c.pt", "eval.episodes=0"], "eval.episodes must be >= 1, got 0"),
        ("collect", ["policy=reranked", "policy.critic_path=c.pt", "policy.n=0"], "policy.n must be >= 1, got 0"),
        ("train_critic", ["critic=mc", "dataset=d", "within_state.n=1"], "within_state.n must be >= 2, got 1"),
        ("demo", ["eval.n=[0]"], r"eval.n\[0\] must be >= 1, got 0"),
        ("collect", ["workers=0"], "workers must be >= 1, got 0"),
        ("collect", ["envs_per_worker=-1"], "envs_per_worker must be >= 1, got -1"),
    ],
)
def test_sizes_are_checked_in_every_config_nested_ones_too(command, overrides, message):
    from rl.cli import compose

    with pytest.raises(ValueError, match=f"^{message}$"):
        compose(command, overrides)


def test_zero_stays_where_it_means_off():
    from rl.cli import compose

    assert compose("improve", ["base=b.pt", "critic_path=c.pt", "rounds=0"]).rounds == 0
    assert compose("train_critic", ["critic=mc", "dataset=d", "within_state.states=0"]).within_state.states == 0
    cfg = compose("evaluate", ["critic_path=c.pt", "branched.states=0", "videos=0"])
    assert (cfg.branched.states, cfg.videos) == (0, 0)


def test_a_plus_key_the_schema_lacks_is_refused_like_the_typo(tmp_path):
    typo = _cli("rl.collect", "episods=10", f"hydra.run.dir={tmp_path}/h")
    added = _cli("rl.collect", "+episods=10", f"hydra.run.dir={tmp_path}/h")
    assert typo == added == (2, ["rerank-collect: error: unknown key 'episods': did you mean 'episodes'?"])


def test_plus_still_adds_to_a_plain_dict_node():
    from rl.cli import compose

    assert compose("collect", ["+ray.resources_per_worker.sim=1"]).ray.resources_per_worker == {"sim": 1}
    with pytest.raises(ValueError, match=r"^unknown key 'ray.foo'; the valid keys of ray are address, "):
        compose("collect", ["+ray.foo=1"])
    with pytest.raises(ValueError, match=r"^unknown key 'eval.episdes': did you mean 'eval.episodes'\?$"):
        compose("improve", ["base=b.pt", "critic_path=c.pt", "eval.episdes=3"])


def test_a_misspelt_task_names_the_tasks_and_the_closest(tmp_path):
    code, err = _cli("rl.collect", "task=lift_cub", f"hydra.run.dir={tmp_path}/h")
    assert (code, err) == (
        2,
        [
            "rerank-collect: error: unknown task 'lift_cub'; the task options are "
            "fold_towel, gym, lift_cube, metaworld, reach: did you mean 'lift_cube'?"
        ],
    )
    assert "_schema" not in err[0], "the schemas' internal entries are no options"


def test_a_truncated_critic_checkpoint_is_one_line(tmp_path):
    whole = tmp_path / "whole.pt"
    torch.save({"weights": torch.zeros(64, 64)}, whole)
    critic = tmp_path / "critic.pt"
    critic.write_bytes(whole.read_bytes()[:100])
    code, err = _cli("rerank.evaluate", f"critic_path={critic}", f"out={tmp_path}/eval", f"hydra.run.dir={tmp_path}/h")
    assert (code, err) == (
        2,
        [
            f"rerank-eval: error: critic checkpoint {critic.resolve()} is truncated or corrupt "
            "(100 bytes): retrain it or copy it again"
        ],
    )


@pytest.mark.parametrize("size", [0, 2, 100])
def test_a_truncated_policy_checkpoint_is_one_line(tmp_path, size):
    from rl.policies.flow import FlowChunkPolicy

    whole = tmp_path / "whole.pt"
    torch.save({"weights": torch.zeros(64, 64)}, whole)
    policy = tmp_path / "policy.pt"
    policy.write_bytes(whole.read_bytes()[:size])
    with pytest.raises(
        ValueError,
        match=rf"^flow policy checkpoint {policy} is truncated or corrupt \({size} bytes\): "
        "retrain it or copy it again$",
    ):
        FlowChunkPolicy.load(policy)


def test_the_front_door_stays_light(tmp_path):
    """--help, --cfg job and a config error need Hydra and the schemas only: no torch, torchrl, MuJoCo."""
    probe = (
        "import sys, rl.schemas, rl.cli, rl.collect, rl.train, rl.export, rl.import_data, rerank.commands; "
        "print(sorted(m for m in ('torch', 'torchrl', 'tensordict', 'mujoco') if m in sys.modules))"
    )
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert (r.returncode, r.stdout.strip()) == (0, "[]"), r.stderr
    r = subprocess.run([sys.executable, "-m", "rl.collect", "--help"], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "rerank-collect is powered by Hydra" in r.stdout and "task: fold_towel, gym, lift_cube, metaworld, reach" in r.stdout
    assert "episodes: 200" in r.stdout and "_schema" not in r.stdout
    r = subprocess.run(
        [sys.executable, "-m", "rl.collect", "--cfg", "job", "episodes=3"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert r.returncode == 0 and "episodes: 3" in r.stdout, r.stderr
    assert not (tmp_path / "outputs").exists(), "--help and --cfg set up no run"
