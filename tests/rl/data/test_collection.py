"""The collection's progress bar (a success rate only for a task with a success signal) and its
config: a typed :class:`~rl.data.config.CollectConfig`, or a mapping checked against it."""

import re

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
        policy = {
            "name": "scripted",
            "_target_": "rl.policies.scripted.make_scripted",
            "task_name": "lift_cube",
            "noise": 1.0,
            "chunk_len": 16,
        }
    collect(
        {
            "task": task_cfg,
            "policy": policy,
            "episodes": 2,
            "workers": 1,
            "envs_per_worker": 2,
            "variant_set": "seen",
            "out": str(tmp_path / "d"),
            "seed": 0,
            "gamma": 0.99,
            "replan_every": 8,
            "shard_episodes": 2,
            "progress": True,
            "torch_threads": 1,
        }
    )
    bar = capsys.readouterr().err.split("\r")[-1]  # tqdm's last redraw, on close
    assert "2/2" in bar and "steps_s=" in bar, bar
    assert ("success=" in bar) == shows_success, bar


def _reach(out, **over) -> dict:
    return {
        "task": {"name": "reach", "shaped_reward": False},
        "policy": {
            "name": "scripted",
            "_target_": "rl.policies.scripted.make_scripted",
            "task_name": "reach",
            "noise": 1.0,
            "chunk_len": 16,
        },
        "episodes": 2,
        "workers": 1,
        "envs_per_worker": 2,
        "variant_set": "seen",
        "out": str(out),
        "seed": 0,
        "gamma": 0.99,
        "replan_every": 8,
        "shard_episodes": 2,
        "progress": False,
        "torch_threads": 1,
        **over,
    }


@pytest.mark.parametrize(
    "over, message",
    [
        ({"episods": 4}, "unknown key 'episods': did you mean 'episodes'?"),
        (
            {"policy": {"name": "scripted", "task_name": "reach", "chunk_length": 4}},
            "unknown key 'policy.chunk_length': did you mean 'policy.chunk_len'?",
        ),
        ({"task": {"name": "reach", "shaped": True}}, "unknown key 'task.shaped': did you mean 'task.shaped_reward'?"),
    ],
)
def test_a_mapping_with_an_unknown_key_is_refused_before_anything_is_written(tmp_path, over, message):
    out = tmp_path / "d"
    with pytest.raises(ValueError, match=re.escape(message)):
        collect(_reach(out, **over))
    assert not out.exists()


def test_a_typed_config_is_accepted_and_the_manifest_records_it_and_the_built_policys_chunk_len(tmp_path):
    from rl.cli import compose
    from rl.config import plain
    from rl.data.config import CollectConfig
    from rl.data.dataset import EpisodeDataset

    cfg = compose(
        "collect",
        [
            "task=reach",
            "policy=scripted",
            "policy.chunk_len=8",
            "replan_every=4",
            "episodes=2",
            "workers=1",
            "envs_per_worker=2",
            f"out={tmp_path / 'd'}",
            "progress=false",
            "torch_threads=1",
        ],
    )
    assert isinstance(cfg, CollectConfig)
    m = EpisodeDataset.open(collect(cfg)).manifest
    assert m["chunk_len"] == 8 and m["replan_every"] == 4 and m["episodes"] == 2
    assert m["policy"] == plain(cfg.policy) and m["task_config"] == plain(cfg.task) and m["variant_set"] == "seen"
    assert (
        m["policy"]["chunk_len"] == 8 and m["task_config"]["chunk_frame"] == "relative"
    )  # configs/task/reach.yaml's, as a string


def test_a_dataset_whose_manifest_recorded_a_partial_policy_dict_resumes(tmp_path):
    """A collection called with a policy dict that left out some of the schema's fields recorded
    only those it gave (before configs were typed); resuming it compares the policy with the
    schema's defaults filled in, so it continues instead of refusing a 'different config'."""
    import json

    from rl.data.dataset import EpisodeDataset
    from rl.data.store import MANIFEST

    out = tmp_path / "d"
    collect(_reach(out))
    manifest = json.loads((out / MANIFEST).read_text())
    manifest["policy"] = {k: v for k, v in manifest["policy"].items() if k not in ("task_id", "noise_hold")}
    (out / MANIFEST).write_text(json.dumps(manifest))
    assert EpisodeDataset.open(collect(_reach(out, episodes=3))).episode_ids() == [0, 1, 2]
    with pytest.raises(ValueError, match="collected with a different config .*policy"):
        collect(_reach(out, episodes=4, policy={**_reach(out)["policy"], "noise": 0.5}))
