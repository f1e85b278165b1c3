"""The collection's progress bar: a success rate only for a task with a success signal."""

import pytest

from rl.data.collection import collect, progress_postfix, task_has_success


def test_the_postfix_names_success_only_where_the_task_has_a_signal():
    assert progress_postfix(True, 3, 4, 100, 2.0) == {"success": "0.75", "steps_s": "50"}
    assert progress_postfix(False, 0, 4, 100, 2.0) == {"steps_s": "50"}
    assert task_has_success({"name": "lift_cube", "shaped_reward": False})
    assert not task_has_success({"name": "gym", "id": "Pendulum-v1"})  # no is_success, no success=terminated


@pytest.fixture(scope="module")
def ppo(tmp_path_factory):
    from stable_baselines3 import PPO

    path = tmp_path_factory.mktemp("ppo") / "ppo.zip"
    PPO("MlpPolicy", "Pendulum-v1", n_steps=64, batch_size=32, seed=0, device="cpu", policy_kwargs={"net_arch": [8]}).save(path)
    return path


@pytest.mark.parametrize("task, shows_success", [("pendulum", False), ("lift_cube", True)])
def test_the_bar_as_shown(task, shows_success, ppo, tmp_path, capsys):
    if task == "pendulum":
        task_cfg, policy = {"name": "gym", "id": "Pendulum-v1", "max_episode_steps": 5}, {"name": "sb3", "path": str(ppo)}
    else:
        task_cfg = {"name": "lift_cube", "shaped_reward": False}
        policy = {"name": "scripted", "_target_": "rl.policies.scripted.make_scripted", "task_name": "lift_cube", "noise": 1.0,
                  "chunk_len": 16}
    collect({"task": task_cfg, "policy": policy, "episodes": 2, "workers": 1, "envs_per_worker": 2, "variant_set": "seen",
             "out": str(tmp_path / "d"), "seed": 0, "gamma": 0.99, "replan_every": 8, "shard_episodes": 2, "progress": True,
             "torch_threads": 1})
    bar = capsys.readouterr().err.split("\r")[-1]  # tqdm's last redraw, on close
    assert "2/2" in bar and "steps_s=" in bar, bar
    assert ("success=" in bar) == shows_success, bar
