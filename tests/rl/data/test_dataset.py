"""Collect a small real dataset, then check its tables, returns and splits."""

import json
import warnings

import pytest
import torch

from rl import keys
from rl.data.collection import collect
from rl.data.dataset import EpisodeDataset, UnionColumnsWarning

GAMMA = 0.9


def _collect_scripted(out, task: str, *, episodes: int, envs: int, noise: float = 1.0, seed: int = 0, shaped: bool = True):
    """A small scripted collection of ``task`` (seen variants, one worker, shards of 2 episodes) into ``out``."""
    return collect(
        {
            "task": {"name": task, "shaped_reward": shaped},
            "policy": {
                "name": "scripted",
                "_target_": "rl.policies.scripted.make_scripted",
                "task_name": task,
                "noise": noise,
                "chunk_len": 16,
            },
            "episodes": episodes,
            "workers": 1,
            "envs_per_worker": envs,
            "variant_set": "seen",
            "out": str(out),
            "seed": seed,
            "gamma": GAMMA,
            "replan_every": 8,
            "shard_episodes": 2,
            "progress": False,
        }
    )


@pytest.fixture(scope="module")
def reach_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("data") / "reach"
    _collect_scripted(out, "reach", episodes=6, envs=3)  # shaped (dense) rewards make the return check bite
    return EpisodeDataset.open(out)


def test_manifest_has_the_documented_fields(reach_dataset):
    m = reach_dataset.manifest
    for field in (
        "schema_version",
        "task",
        "variant_set",
        "policy",
        "gamma",
        "chunk_len",
        "replan_every",
        "episodes",
        "success_rate",
        "env_steps",
        "seed",
    ):
        assert field in m
    assert m["episodes"] == 6 and m["task"] == "reach" and m["gamma"] == GAMMA
    assert m["env_steps"] == reach_dataset.steps().shape[0]


def test_return_to_go_is_the_discounted_sum_of_recorded_rewards(reach_dataset):
    steps, dec = reach_dataset.steps(), reach_dataset.decisions()
    for ep in torch.unique(steps[keys.EPISODE]).tolist():
        rows = steps[steps[keys.EPISODE] == ep]
        rows = rows[torch.argsort(rows[keys.STEP])]
        r = rows["next", "reward"].reshape(-1).double()
        expected = torch.tensor(
            [sum(GAMMA**j * float(r[t + j]) for j in range(len(r) - t)) for t in range(len(r))], dtype=torch.float64
        )
        torch.testing.assert_close(rows[keys.RETURN_TO_GO].double(), expected, atol=1e-5, rtol=1e-5)
        d = dec[dec[keys.EPISODE] == ep]
        torch.testing.assert_close(d[keys.RETURN_TO_GO].double(), expected[d[keys.DECISION_T]], atol=1e-5, rtol=1e-5)
        # executed lengths tile the episode
        assert int(d[keys.EXEC_LEN].sum()) == len(r)


def test_decisions_hold_the_full_chunk(reach_dataset):
    dec = reach_dataset.decisions()
    assert dec[keys.CHUNK].shape[1:] == (16, 16)
    assert (dec[keys.EXEC_LEN] <= 8).all()
    assert "sim_state" in dec.keys()


def test_episode_split_holds_out_whole_episodes(reach_dataset):
    split = reach_dataset.split(by="episode", val_fraction=0.34, seed=0)
    train_eps = set(split.train[keys.EPISODE].tolist())
    val_eps = set(split.val[keys.EPISODE].tolist())
    assert val_eps and train_eps and not train_eps & val_eps
    assert len(split.train) + len(split.val) == len(reach_dataset.decisions())


def test_variant_split_holds_out_whole_variants(reach_dataset):
    split = reach_dataset.split(by="variant", val_fraction=0.34, seed=0)
    assert not set(split.train[keys.VARIANT].tolist()) & set(split.val[keys.VARIANT].tolist())


def test_opening_a_folder_that_is_not_a_dataset(tmp_path):
    with pytest.raises(FileNotFoundError, match="rerank-collect"):
        EpisodeDataset.open(tmp_path)


def test_resume_with_a_different_config_is_refused(reach_dataset):
    cfg = {
        "task": {"name": "reach"},
        "policy": {
            "name": "scripted",
            "_target_": "rl.policies.scripted.make_scripted",
            "task_name": "reach",
            "noise": 0.5,
            "chunk_len": 16,
        },
        "episodes": 6,
        "workers": 1,
        "envs_per_worker": 2,
        "variant_set": "seen",
        "out": str(reach_dataset.root),
        "seed": 0,
        "gamma": GAMMA,
        "replan_every": 8,
        "shard_episodes": 2,
        "progress": False,
    }
    with pytest.raises(ValueError, match="different config"):
        collect(cfg)
    assert json.loads((reach_dataset.root / "manifest.json").read_text())["episodes"] == 6


def test_dik_check_on_recorded_steps(reach_dataset, tmp_path):
    """rerank-dik-check --dataset: the round trip on the recorded (joints, command) pairs."""
    from rl.dik_check import main

    out = tmp_path / "dik.json"
    assert main(["--dataset", str(reach_dataset.root), "--samples", "300", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["source"] == str(reach_dataset.root)
    assert report["samples"] == min(300, reach_dataset.steps().shape[0])
    assert report["nan_count"] == 0
    assert report["position_m"]["median"] < 1e-4


def test_a_union_of_datasets_keeps_every_rows_source_and_whole_episodes(reach_dataset, tmp_path):
    from rl.data.dataset import UnionDataset, open_datasets

    other_out = tmp_path / "other"
    _collect_scripted(other_out, "reach", episodes=4, envs=4, noise=0.5, seed=1)
    union = open_datasets([reach_dataset.root, other_out])
    assert isinstance(union, UnionDataset) and union.num_episodes == 10
    dec = union.decisions()
    assert dec.shape[0] == reach_dataset.decisions().shape[0] + EpisodeDataset.open(other_out).decisions().shape[0]
    source, ep = dec[keys.SOURCE], dec[keys.EPISODE]
    assert set(source.tolist()) == {0, 1} and torch.equal(ep // UnionDataset.EPISODE_STRIDE, source)
    assert len(set(union.episode_ids())) == 10 and union.manifest["sources"] == [str(reach_dataset.root), str(other_out)]
    split = union.split(by="episode", val_fraction=0.3, seed=0)
    held = set(split.val[keys.EPISODE].tolist())
    assert held and not held & set(split.train[keys.EPISODE].tolist()), "an episode is split across train and val"
    assert union.hash != reach_dataset.hash and open_datasets([reach_dataset.root]).hash == reach_dataset.hash


def test_a_union_refuses_datasets_of_different_tasks(reach_dataset, tmp_path):
    from rl.data.dataset import open_datasets

    lift = tmp_path / "lift"
    _collect_scripted(lift, "lift_cube", episodes=2, envs=2, shaped=False)
    with pytest.raises(ValueError, match="cannot train one model: task: 'reach' vs 'lift_cube'"):
        open_datasets([reach_dataset.root, lift])


def test_a_union_keeps_the_columns_its_parts_share(reach_dataset, tmp_path):
    """A reranked policy's data has a per-decision ``"info"`` another policy's lacks: the union drops
    it instead of refusing to concatenate, and keeps every shared column and row."""
    from tensordict import TensorDict

    from rl.data import store
    from rl.data.dataset import open_datasets

    extra = tmp_path / "with_info"
    for shard in reach_dataset.shards:
        dec = store.load_table(shard, "decisions").clone()
        dec["info"] = TensorDict({"chosen_index": torch.zeros(dec.shape[0], dtype=torch.int64)}, [dec.shape[0]])
        store.commit_shard(extra, shard.name, store.load_table(shard, "steps").clone(), dec, store.read_meta(shard))
    (extra / store.MANIFEST).write_text(json.dumps(reach_dataset.manifest))
    with pytest.warns(
        UnionColumnsWarning, match=rf"decisions table leaves out .*'info.chosen_index' \(missing from {reach_dataset.root}\)$"
    ):
        dec = open_datasets([reach_dataset.root, extra]).decisions()
    assert dec.shape[0] == 2 * reach_dataset.decisions().shape[0] and "info" not in dec.keys()
    assert set(reach_dataset.decisions().keys(True, True)) | {keys.SOURCE} == set(dec.keys(True, True))
    with warnings.catch_warnings():
        warnings.simplefilter("error", UnionColumnsWarning)  # nothing left out, nothing said
        assert "info" in open_datasets([extra, extra]).decisions().keys(), "a column every part has is kept"


def _variant(reach_dataset, out, change) -> None:
    """A copy of ``reach_dataset`` at ``out`` whose decision tables went through ``change``."""
    from rl.data import store

    for shard in reach_dataset.shards:
        dec = change(store.load_table(shard, "decisions").clone())
        store.commit_shard(out, shard.name, store.load_table(shard, "steps").clone(), dec, store.read_meta(shard))
    (out / store.MANIFEST).write_text(json.dumps(reach_dataset.manifest))


def test_a_critics_table_of_a_union_names_what_it_leaves_out_and_refuses_what_a_critic_needs(reach_dataset, tmp_path):
    from rl.data.dataset import open_datasets
    from rl.data.table import decision_table

    no_pose, wide = tmp_path / "no_pose", tmp_path / "wide"
    _variant(reach_dataset, no_pose, lambda d: d.exclude(keys.POSE, keys.NEXT_POSE))
    _variant(reach_dataset, wide, lambda d: d.set(keys.RETURN_TO_GO, d[keys.RETURN_TO_GO].double()))
    with pytest.warns(UnionColumnsWarning, match=rf"'observation.pose' \(missing from {no_pose.resolve()}\)"):
        table = decision_table(open_datasets([reach_dataset.root, no_pose]), cache_root=tmp_path / "cache")
    assert keys.POSE not in table.keys(True, True) and keys.STATE in table.keys(True, True)
    with pytest.raises(
        ValueError, match=r"cannot train one critic: column 'return_to_go' differs: .* \(\) float32; .* \(\) float64"
    ):
        decision_table(open_datasets([reach_dataset.root, wide]), cache_root=tmp_path / "cache")
    with warnings.catch_warnings():
        warnings.simplefilter("error", UnionColumnsWarning)
        decision_table(reach_dataset, cache_root=tmp_path / "cache")  # one dataset: nothing to say
