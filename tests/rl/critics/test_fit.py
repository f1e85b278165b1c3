"""``rerank-train-critic``'s library path on a task without a success signal: its metrics.json is
strict JSON (a figure that does not exist, such as the success AUROC, is ``null``, never ``NaN``)."""

import json

from stable_baselines3 import PPO

from rl.critics.fit import train_critic_from_config
from rl.data.collection import collect


def _no_nan(token: str):
    raise AssertionError(f"metrics.json holds the non-JSON literal {token}")


def test_metrics_of_a_task_without_success_are_strict_json(tmp_path):
    PPO("MlpPolicy", "Pendulum-v1", n_steps=64, batch_size=32, seed=0, device="cpu", policy_kwargs={"net_arch": [8]}).save(tmp_path / "ppo.zip")
    data = collect({"task": {"name": "gym", "id": "Pendulum-v1", "max_episode_steps": 25},
                    "policy": {"name": "sb3", "path": str(tmp_path / "ppo.zip")}, "episodes": 6, "workers": 1,
                    "envs_per_worker": 3, "variant_set": "seen", "out": str(tmp_path / "data"), "seed": 0, "gamma": 0.99,
                    "replan_every": 8, "shard_episodes": 3, "progress": False})
    path, metrics = train_critic_from_config({"critic": {"name": "mc", "hidden_sizes": [16], "ensemble_size": 2, "epochs": 1},
                                              "dataset": str(data), "split_by": "episode", "val_fraction": 0.5,
                                              "logger": "none", "progress": False, "torch_threads": 1, "out": str(tmp_path / "c")})
    written = json.loads((tmp_path / "c" / "metrics.json").read_text(), parse_constant=_no_nan)
    assert written["val_auroc"] is None  # Pendulum has no success: no AUROC, and JSON says so with null
    assert isinstance(written["val_spearman"], float) and written["epochs"] == 1
