"""Minari: project -> Minari -> project returns the same tables; Minari's own loader reads and
iterates what is written; Minari datasets made with Minari's API (no side data) import with
decision rows a critic trains on; rerank-import runs as the README spells it."""

import json
import subprocess
import sys
import warnings

import gymnasium as gym
import minari
import numpy as np
import pytest
import torch
from minari.data_collector.episode_buffer import EpisodeBuffer

from rl import keys
from rl.critics.fit import train_critic_from_config
from rl.data.dataset import EpisodeDataset
from rl.data.formats import export_dataset, import_dataset
from rl.data.formats.config import DataFormat, ExportConfig, ImportConfig, MinariDataFormat, MinariExportConfig


@pytest.fixture
def root(tmp_path, monkeypatch):
    """A Minari datasets root of this test's own (Minari reads $MINARI_DATASETS_PATH)."""
    path = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(path))
    return path


def _export(ds, root, **cfg):
    return export_dataset({"dataset": str(ds.root), "format": "minari", "out": str(root), "minari": {}, **cfg})


def _import(path, out, **cfg):
    return EpisodeDataset.open(import_dataset({"format": "minari", "path": str(path), "out": str(out), **cfg}))


@pytest.mark.parametrize("name", ["lift", "decorated", "pendulum"])
def test_round_trip_gives_the_same_tables(name, request, root, tmp_path, assert_same_tables, same_manifest):
    ds = request.getfixturevalue(name)
    summary = _export(ds, root)
    assert summary["dataset_id"] == f"chunk-rerank/{ds.root.name}-v0"
    back = _import(summary["dataset_id"], tmp_path / "back")  # by id, under $MINARI_DATASETS_PATH
    assert_same_tables(ds, back)
    assert same_manifest(ds, back)
    report = json.loads((back.root / "import_report.json").read_text())
    assert report["format"] == "minari" and report["filled"] == [] and report["dropped"] == []


def test_what_minari_has_no_place_for_is_kept_in_the_side_file(decorated, root):
    """Minari has no step column: the decorated dataset's late-starting steps are kept, as are the
    decision info and a return_to_go no rebuild writes."""
    summary = _export(decorated, root)
    side = json.loads((root / summary["dataset_id"] / "chunk_rerank.json").read_text())
    assert sorted(c["key"] for c in side["tables"]["steps"]) == [[keys.RETURN_TO_GO], [keys.STEP]]
    assert ["info", "chosen"] in [c["key"] for c in side["tables"]["decisions"]]
    assert "extra_f64" in next(minari.load_dataset(summary["dataset_id"]).iterate_episodes()).infos


def test_minaris_loader_reads_the_exported_robot_dataset(lift, root):
    summary = _export(lift, root, minari={"dataset_id": "chunk-rerank/lift-v3", "author": "a tester"})
    dataset = minari.load_dataset("chunk-rerank/lift-v3")
    steps = lift.steps()
    assert dataset.total_episodes == lift.num_episodes and dataset.total_steps == steps.shape[0]
    assert set(dataset.observation_space.spaces) == {"state", "pose", "joints"}
    assert dataset.action_space.shape == (12,) and float(dataset.action_space.high[5]) == pytest.approx(0.035)
    assert dataset.storage.metadata["author"] == {"a tester"} and summary["out"] == str(root / "chunk-rerank" / "lift-v3")
    ep_ids = steps.get(keys.EPISODE)
    for episode, meta, e in zip(
        dataset.iterate_episodes(), dataset.storage.get_episode_metadata(range(lift.num_episodes)), lift.episode_ids()
    ):
        rows = steps[ep_ids == e]
        n = rows.shape[0]
        assert len(episode) == n and episode.observations["state"].shape == (n + 1, 39)
        assert np.array_equal(episode.observations["pose"][:n], rows.get(keys.POSE).numpy())
        assert np.array_equal(episode.observations["state"][n], rows.get(("next", keys.OBS, "state"))[-1].numpy())
        assert np.array_equal(episode.actions, rows.get(keys.ACTION).numpy())
        assert np.array_equal(episode.rewards, rows.get(keys.REWARD).numpy()[:, 0])
        assert episode.terminations[-1] or episode.truncations[-1]
        assert np.array_equal(episode.infos["pose_target"][1:], rows.get(keys.TARGET).numpy())
        assert episode.infos["success"].dtype == np.bool_ and not episode.infos["success"][0]
        assert meta["chunk_rerank_episode"] == e and meta["variant"] == int(rows.get(keys.VARIANT)[0])
    assert (root / "chunk-rerank" / "lift-v3" / "chunk_rerank.json").exists()


def test_a_typed_config_exports_and_imports_and_an_unknown_key_is_refused(lift, root, tmp_path, assert_same_tables):
    with pytest.raises(ValueError, match="unknown key 'minari.dataset_ids': did you mean 'minari.dataset_id'"):
        _export(lift, root, minari={"dataset_ids": "chunk-rerank/typed-v0"})
    with pytest.raises(ValueError, match="unknown key 'gama': did you mean 'gamma'"):
        import_dataset({"format": "minari", "path": "chunk-rerank/typed-v0", "out": str(tmp_path / "o"), "gama": 0.9})
    assert not root.exists()
    cfg = ExportConfig(
        dataset=str(lift.root),
        format=DataFormat.minari,
        out=str(root),
        minari=MinariExportConfig(dataset_id="chunk-rerank/typed-v0", data_format=MinariDataFormat.arrow, description="typed"),
    )
    summary = export_dataset(cfg)
    assert summary["dataset_id"] == "chunk-rerank/typed-v0"
    metadata = minari.load_dataset("chunk-rerank/typed-v0").storage.metadata
    assert metadata["description"] == "typed" and metadata["data_format"] == "arrow"
    back = import_dataset(ImportConfig(format=DataFormat.minari, path=summary["out"], out=str(tmp_path / "back")))
    assert_same_tables(lift, EpisodeDataset.open(back))


def test_minaris_loader_recovers_the_gym_env_of_a_gym_dataset(pendulum, root):
    _export(pendulum, root)
    dataset = minari.load_dataset(f"chunk-rerank/{pendulum.root.name}-v0")
    assert dataset.env_spec.id == "Pendulum-v1" and dataset.env_spec.max_episode_steps == 25
    assert isinstance(dataset.observation_space, gym.spaces.Box) and dataset.observation_space.shape == (3,)
    env = dataset.recover_environment()
    obs, _ = env.reset(seed=0)
    assert dataset.observation_space.shape == obs.shape
    env.close()
    assert "pose_target" not in next(dataset.iterate_episodes()).infos  # the action is the target


def _rollouts(env_id, episodes, seed=0, steps=20):
    env = gym.make(env_id, max_episode_steps=steps)
    out = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        env.action_space.seed(seed + i)
        o, a, r, te, tr = [obs], [], [], [], []
        while True:
            act = env.action_space.sample()
            obs, rew, term, trunc, _ = env.step(act)
            o.append(obs), a.append(act), r.append(rew), te.append(term), tr.append(trunc)
            if term or trunc:
                break
        out.append((np.stack(o), np.stack(a), np.asarray(r, dtype=np.float32), np.asarray(te), np.asarray(tr)))
    env.close()
    return out


def _create(dataset_id, buffers, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # minari's advice to name an author, a permalink, ...
        return minari.create_dataset_from_buffers(dataset_id, buffers, data_format="arrow", **kw)


def test_a_minari_dataset_of_a_gymnasium_env_imports_with_decision_rows(root, tmp_path):
    rolls = _rollouts("Pendulum-v1", 3)
    _create(
        "them/pendulum/random-v0",
        [EpisodeBuffer(observations=o, actions=a, rewards=r, terminations=te, truncations=tr) for o, a, r, te, tr in rolls],
        env="Pendulum-v1",
    )
    ds = _import("them/pendulum/random-v0", tmp_path / "ours", chunk_len=4, replan_every=2)
    steps, dec = ds.steps(), ds.decisions()
    assert ds.manifest["task"] == "gym:Pendulum-v1" and ds.manifest["state_layout"] == [["observation", 3]]
    assert ds.manifest["task_config"] == {"name": "gym", "id": "Pendulum-v1"}
    o, a, r, te, tr = rolls[1]
    rows = steps[steps.get(keys.EPISODE) == 1]
    assert np.array_equal(rows.get(keys.STATE).numpy(), o[:-1]) and np.array_equal(
        rows.get(("next", keys.OBS, "state")).numpy(), o[1:]
    )
    assert np.array_equal(rows.get(keys.ACTION).numpy(), a) and np.array_equal(rows.get(keys.REWARD).numpy()[:, 0], r)
    assert rows.get(keys.TRUNCATED)[-1] and not rows.get(keys.DONE)[:-1].any()
    d = dec[dec.get(keys.EPISODE) == 1]
    assert d.get(keys.DECISION_T).tolist() == list(range(0, 20, 2)) and d.get(keys.CHUNK).shape[1:] == (4, 1)
    assert torch.equal(d.get(keys.CHUNK)[0], rows.get(keys.TARGET)[:4])
    assert float(d.get(keys.REWARD_K)[0]) == pytest.approx(float(r[0]) + 0.99 * float(r[1]), rel=1e-6)
    report = json.loads((ds.root / "import_report.json").read_text())
    assert any("next.success: false" in x for x in report["filled"])
    _, metrics = train_critic_from_config(
        {
            "critic": {"name": "mc", "hidden_sizes": [16], "ensemble_size": 2, "epochs": 2},
            "dataset": str(ds.root),
            "within_state": {"states": 0},
            "seed": 0,
            "val_fraction": 0.34,
            "logger": "none",
            "progress": False,
            "torch_threads": 1,
            "out": str(tmp_path / "critic"),
        }
    )
    assert metrics["epochs"] == 2 and np.isfinite(metrics["val_loss"])


def test_a_dict_observation_dataset_imports_its_parts_as_the_state(root, tmp_path):
    rolls = _rollouts("Pendulum-v1", 2, seed=5, steps=12)
    goal = np.array([0.5, -0.5])
    space = gym.spaces.Dict(
        {"observation": gym.spaces.Box(-8, 8, (3,), np.float64), "desired_goal": gym.spaces.Box(-1, 1, (2,), np.float64)}
    )
    buffers = [
        EpisodeBuffer(
            observations={"observation": o.astype(np.float64), "desired_goal": np.tile(goal, (len(o), 1))},
            actions=a,
            rewards=r,
            terminations=te,
            truncations=tr,
            infos={"success": [False] * (len(o) - 1) + [True]},
        )
        for o, a, r, te, tr in rolls
    ]
    _create("them/goals-v0", buffers, observation_space=space, action_space=gym.spaces.Box(-2, 2, (1,), np.float32))
    ds = _import(root / "them" / "goals-v0", tmp_path / "ours")  # a dataset folder works too
    state = ds.steps().get(keys.STATE)
    assert state.dtype == torch.float32 and state.shape[1] == 5
    # in the space's order (gymnasium sorts a Dict's keys)
    assert torch.equal(state[0], torch.tensor([*goal, *rolls[0][0][0]], dtype=torch.float32))
    assert ds.manifest["state_layout"] == [["desired_goal", 2], ["observation", 3]] and ds.success_rate() == 1.0
    assert ds.manifest["task"] == "minari:them/goals-v0"
    report = json.loads((ds.root / "import_report.json").read_text())
    assert any("cast from float64" in x for x in report["filled"]) and any("concatenated" in x for x in report["filled"])


def test_mistakes_get_one_line_errors(lift, root, tmp_path):
    with pytest.raises(FileNotFoundError, match="no Minari dataset 'them/none-v0'") as err:
        import_dataset({"format": "minari", "path": "them/none-v0", "out": str(tmp_path / "o")})
    assert "\n" not in str(err.value)  # rerank-import prints it as one line
    with pytest.raises(FileNotFoundError, match="not a Minari dataset"):
        import_dataset({"format": "minari", "path": str(tmp_path), "out": str(tmp_path / "o")})
    rolls = _rollouts("CartPole-v1", 1)
    _create(
        "them/cartpole-v0",
        [EpisodeBuffer(observations=o, actions=a, rewards=r, terminations=te, truncations=tr) for o, a, r, te, tr in rolls],
        env="CartPole-v1",
    )
    with pytest.raises(ValueError, match="Discrete.*Box of real-valued actions"):
        import_dataset({"format": "minari", "path": "them/cartpole-v0", "out": str(tmp_path / "o")})
    with pytest.raises(ValueError, match="Malformed dataset ID"):
        _export(lift, root, minari={"dataset_id": "no version here!"})
    _export(lift, root)
    with pytest.raises(ValueError, match="overwrite=true"):
        _export(lift, root)
    _export(lift, root, overwrite=True)  # replaces its own kind of folder


def test_rerank_import_as_the_readme_spells_it(lift, root, tmp_path, assert_same_tables):
    summary = _export(lift, root)
    cmd = [sys.executable, "-m", "rl.import_data", "format=minari", f"path={summary['dataset_id']}", f"out={tmp_path / 'back'}"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "restored: decision rows" in r.stdout
    assert_same_tables(lift, EpisodeDataset.open(tmp_path / "back"))
