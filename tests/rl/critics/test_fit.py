"""``rerank-train-critic``'s library path: on a task without a success signal its metrics.json is
strict JSON (a figure that does not exist, such as the success AUROC, is ``null``, never ``NaN``);
it takes the command's typed config or a mapping of its fields, and refuses an unknown key."""

import json

import pytest
import torch
from stable_baselines3 import PPO

from rl.cli import compose
from rl.config import plain
from rl.critics.fit import train_critic_from_config
from rl.critics.train_config import TrainCriticConfig
from rl.data.collection import collect
from tests.rl.synthetic_decisions import make_decisions, write_dataset


def _no_nan(token: str):
    raise AssertionError(f"metrics.json holds the non-JSON literal {token}")


def test_metrics_of_a_task_without_success_are_strict_json(tmp_path):
    PPO("MlpPolicy", "Pendulum-v1", n_steps=64, batch_size=32, seed=0, device="cpu", policy_kwargs={"net_arch": [8]}).save(
        tmp_path / "ppo.zip"
    )
    data = collect(
        {
            "task": {"name": "gym", "id": "Pendulum-v1", "max_episode_steps": 25},
            "policy": {"name": "sb3", "path": str(tmp_path / "ppo.zip")},
            "episodes": 6,
            "workers": 1,
            "envs_per_worker": 3,
            "variant_set": "seen",
            "out": str(tmp_path / "data"),
            "seed": 0,
            "gamma": 0.99,
            "replan_every": 8,
            "shard_episodes": 3,
            "progress": False,
        }
    )
    path, metrics = train_critic_from_config(
        {
            "critic": {"name": "mc", "hidden_sizes": [16], "ensemble_size": 2, "epochs": 1},
            "dataset": str(data),
            "within_state": {"states": 0},
            "split_by": "episode",
            "val_fraction": 0.5,
            "logger": "none",
            "progress": False,
            "torch_threads": 1,
            "out": str(tmp_path / "c"),
        }
    )
    written = json.loads((tmp_path / "c" / "metrics.json").read_text(), parse_constant=_no_nan)
    assert written["val_auroc"] is None  # Pendulum has no success: no AUROC, and JSON says so with null
    assert isinstance(written["val_spearman"], float) and written["epochs"] == 1


def test_an_unknown_key_in_a_mapping_is_refused_before_any_work():
    with pytest.raises(ValueError, match=r"^TrainCriticConfig: unknown key 'split': did you mean 'split_by'\?$"):
        train_critic_from_config({"critic": {"name": "mc"}, "dataset": "no/such/data", "split": "episode"})
    with pytest.raises(
        ValueError, match=r"^TrainCriticConfig: unknown key 'critic.ensemble': did you mean 'critic.ensemble_size'\?$"
    ):
        train_critic_from_config({"critic": {"name": "mc", "ensemble": 2}, "dataset": "no/such/data"})
    with pytest.raises(
        ValueError, match=r"^TrainCriticConfig: unknown key 'within_state.state': did you mean 'within_state.states'\?$"
    ):
        train_critic_from_config({"critic": {"name": "mc"}, "dataset": "no/such/data", "within_state": {"state": 2}})


def test_the_typed_config_and_its_mapping_train_the_same_critic(tmp_path):
    data = write_dataset(tmp_path / "data", make_decisions(24, seed=3))
    cfg = compose(
        "train_critic",
        [
            f"dataset={data}",
            "critic=mc",
            "critic.epochs=1",
            "critic.ensemble_size=2",
            "critic.hidden_sizes=[16]",
            "critic.device=cpu",
            "seed=4",
            "within_state.states=0",
            "logger=none",
            "progress=false",
            "torch_threads=1",
            f"out={tmp_path / 'typed'}",
        ],
    )
    assert isinstance(cfg, TrainCriticConfig)
    typed_path, typed_metrics = train_critic_from_config(cfg)
    mapping = {**plain(cfg), "out": str(tmp_path / "mapping")}
    path, metrics = train_critic_from_config(mapping)
    written = json.loads((tmp_path / "typed" / "metrics.json").read_text())
    assert (
        written["config"] == plain(cfg) and written["config"]["split_by"] == "episode"
    )  # as the command wrote it: enums as strings
    assert metrics["config"] == mapping and metrics["critic_config"] == typed_metrics["critic_config"]
    assert metrics["critic_config"]["seed"] == 4  # the command's seed is the critic's
    a, b = torch.load(typed_path, weights_only=False), torch.load(path, weights_only=False)
    assert a["config"] == b["config"] and a["weights"].keys() == b["weights"].keys()
    assert all(torch.equal(a["weights"][k], b["weights"][k]) for k in a["weights"])
