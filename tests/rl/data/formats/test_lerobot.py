"""LeRobot v3.0: project -> LeRobot -> project returns the same tables; what is written follows
LeRobot's documented v3 layout field by field; a LeRobot dataset written by hand (no side data)
imports with decision rows a critic trains on; rerank-export runs as the README spells it."""

import json
import math
import subprocess
import sys

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch

from rl import keys
from rl.critics.fit import train_critic_from_config
from rl.data.dataset import EpisodeDataset
from rl.data.formats import export_dataset, import_dataset
from rl.data.formats.config import DataFormat, ExportConfig, ImportConfig, LeRobotExportConfig

# LeRobot's documentation of the v3.0 format (LeRobotDataset v3.0; its loader's DatasetInfo and
# DEFAULT_FEATURES): the fields a dataset must have, listed here independently of the writer.
INFO_FIELDS = (
    "codebase_version",
    "robot_type",
    "total_episodes",
    "total_frames",
    "total_tasks",
    "chunks_size",
    "data_files_size_in_mb",
    "video_files_size_in_mb",
    "fps",
    "splits",
    "data_path",
    "video_path",
    "features",
)
DEFAULT_FEATURES = {
    "timestamp": "float32",
    "frame_index": "int64",
    "episode_index": "int64",
    "index": "int64",
    "task_index": "int64",
}
FEATURE_FIELDS = ("dtype", "shape", "names")
EPISODE_COLUMNS = (
    "episode_index",
    "tasks",
    "length",
    "data/chunk_index",
    "data/file_index",
    "dataset_from_index",
    "dataset_to_index",
    "meta/episodes/chunk_index",
    "meta/episodes/file_index",
)
STAT_FIELDS = ("min", "max", "mean", "std", "count")
QUANTILES = ("q01", "q10", "q50", "q90", "q99")
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"


def _export(ds, out, **cfg):
    return export_dataset({"dataset": str(ds.root), "format": "lerobot", "out": str(out), "lerobot": {}, **cfg})


def _import(path, out, **cfg):
    return EpisodeDataset.open(import_dataset({"format": "lerobot", "path": str(path), "out": str(out), **cfg}))


@pytest.mark.parametrize("name", ["lift", "decorated", "pendulum"])
def test_round_trip_gives_the_same_tables(name, request, tmp_path, assert_same_tables, same_manifest):
    ds = request.getfixturevalue(name)
    _export(ds, tmp_path / "lerobot")
    back = _import(tmp_path / "lerobot", tmp_path / "back")
    assert_same_tables(ds, back)
    assert same_manifest(ds, back)
    assert back.episode_ids() == ds.episode_ids() and back.success_rate() == ds.success_rate()
    report = json.loads((back.root / "import_report.json").read_text())
    assert report["format"] == "lerobot" and report["filled"] == [] and report["dropped"] == []


def test_the_residual_columns_are_kept_not_lost(decorated, tmp_path):
    """The decorated dataset's return_to_go carries bits no rebuild writes (-0.0, NaN): the export
    keeps that column in the side file and says so there."""
    _export(decorated, tmp_path / "lerobot")
    side = json.loads((tmp_path / "lerobot" / "meta" / "chunk_rerank.json").read_text())
    assert [c["key"] for c in side["tables"]["steps"]] == [[keys.RETURN_TO_GO]]
    assert ["info", "chosen"] in [c["key"] for c in side["tables"]["decisions"]]
    assert "extra_f64" in json.loads((tmp_path / "lerobot" / "meta" / "info.json").read_text())["features"]


def _arrow_type(ft):
    base = pa.from_numpy_dtype(np.dtype(ft["dtype"]))
    return base if ft["shape"] == [1] else pa.list_(base, ft["shape"][0])


def test_written_dataset_follows_the_documented_v3_layout(lift, tmp_path):
    root = tmp_path / "lerobot"
    _export(lift, root)
    info = json.loads((root / "meta" / "info.json").read_text())
    for field in INFO_FIELDS:
        assert field in info, field
    assert info["codebase_version"] == "v3.0" and info["fps"] == 30 and info["chunks_size"] == 1000
    assert info["data_path"] == DATA_PATH and info["video_path"] is None  # no camera frames recorded
    n_eps, n = lift.num_episodes, lift.steps().shape[0]
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (n_eps, n, 1)
    assert info["splits"] == {"train": f"0:{n_eps}"}
    feats = info["features"]
    for name, ft in feats.items():
        assert all(f in ft for f in FEATURE_FIELDS), name
        assert isinstance(ft["shape"], list) and all(isinstance(s, int) for s in ft["shape"])
        assert ft["names"] is None or len(ft["names"]) == math.prod(ft["shape"])
    for name, dtype in DEFAULT_FEATURES.items():
        assert feats[name]["dtype"] == dtype and feats[name]["shape"] == [1]
    for name in ("observation.state", "action", "next.reward", "next.done"):
        assert name in feats
    assert feats["observation.state"]["shape"] == [39] and feats["action"]["names"][0] == "left_shoulder_pan"

    episodes = pq.read_table(root / EPISODES_PATH.format(chunk_index=0, file_index=0)).to_pydict()
    for col in EPISODE_COLUMNS:
        assert col in episodes, col
    for name in feats:
        for stat in STAT_FIELDS:
            assert f"stats/{name}/{stat}" in episodes, (name, stat)
    assert episodes["episode_index"] == list(range(n_eps))
    assert episodes["dataset_from_index"][0] == 0 and episodes["dataset_to_index"][-1] == n
    assert episodes["dataset_from_index"][1:] == episodes["dataset_to_index"][:-1]
    tasks = pq.read_table(root / "meta" / "tasks.parquet")
    assert tasks.column_names == ["task_index", "task"] and tasks.column("task").to_pylist() == ["lift_cube"]
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["task"]  # LeRobot reads a task-indexed frame
    assert all(t == ["lift_cube"] for t in episodes["tasks"])

    frames = []
    for e in range(n_eps):
        path = root / DATA_PATH.format(chunk_index=episodes["data/chunk_index"][e], file_index=episodes["data/file_index"][e])
        table = pq.read_table(path)
        assert {f.name: f.type for f in table.schema} == {k: _arrow_type(ft) for k, ft in feats.items()}
        rows = table.filter(pa.compute.equal(table.column("episode_index"), e))
        index = rows.column("index").to_numpy()
        assert index[0] == episodes["dataset_from_index"][e] and index[-1] + 1 == episodes["dataset_to_index"][e]
        assert len(rows) == episodes["length"][e]
        frames.append(rows)
    data = pa.concat_tables(frames)
    assert data.column("index").to_pylist() == list(range(n))
    fi = data.column("frame_index").to_numpy()
    assert np.array_equal(data.column("timestamp").to_numpy(), (fi / 30).astype(np.float32))
    assert np.array_equal(fi, lift.steps().get(keys.STEP).numpy())

    stats = json.loads((root / "meta" / "stats.json").read_text())
    for name, ft in feats.items():
        for stat in STAT_FIELDS + QUANTILES:
            assert np.shape(stats[name][stat]) == ((1,) if stat == "count" else tuple(ft["shape"])), (name, stat)
    assert stats["next.reward"]["count"] == [n]
    reward = lift.steps().get(keys.REWARD).numpy().astype(np.float64)
    assert np.isclose(stats["next.reward"]["mean"][0], reward.mean()) and stats["next.reward"]["max"][0] == reward.max()


def test_data_files_hold_many_episodes_and_split_past_the_size_limit(lift, tmp_path, assert_same_tables):
    _export(lift, tmp_path / "lerobot", lerobot={"data_files_size_in_mb": 0.1})
    files = sorted((tmp_path / "lerobot" / "data").rglob("*.parquet"))
    assert len(files) > 1
    sizes = [len(set(pq.read_table(f, columns=["episode_index"]).column(0).to_pylist())) for f in files]
    assert sum(sizes) == lift.num_episodes and max(sizes) > 1
    assert_same_tables(lift, _import(tmp_path / "lerobot", tmp_path / "back"))


def test_without_side_data_the_export_says_what_it_drops(lift, tmp_path):
    summary = _export(lift, tmp_path / "lerobot", side_data=False)
    assert not (tmp_path / "lerobot" / "meta" / "chunk_rerank.json").exists()
    dropped = " ".join(summary["dropped"])
    assert "variants" in dropped and "full sampled chunks" in dropped and "sim_state" in dropped
    back = _import(tmp_path / "lerobot", tmp_path / "back", chunk_len=16, replan_every=8)
    s, b = lift.steps(), back.steps()
    for key in (keys.STATE, keys.ACTION, keys.TARGET, keys.REWARD, keys.DONE, keys.SUCCESS_NEXT, keys.STEP):
        assert torch.equal(s.get(key), b.get(key)), key
    assert torch.equal(torch.unique(s.get(keys.EPISODE)), torch.unique(b.get(keys.EPISODE)))
    # the frames' decisions: one every 8 steps with the executed targets as chunks
    dec = back.decisions()
    assert dec.shape[0] == lift.decisions().shape[0] and torch.equal(
        dec.get(keys.RETURN_TO_GO), lift.decisions().get(keys.RETURN_TO_GO)
    )
    assert "sim_state" not in dec.keys() and back.manifest["task"].startswith("lerobot:")


def _write_foreign(root, lengths=(30, 25, 41), fps=10):
    """A LeRobot v3.0 dataset as another tool writes one: frames of three episodes in two files
    (stored out of order), observation.state and .environment_state, a video feature, no side data."""
    rng = np.random.default_rng(0)
    n = sum(lengths)
    ep = np.repeat(np.arange(len(lengths)), lengths)
    fi = np.concatenate([np.arange(k) for k in lengths])
    last = fi == np.asarray(lengths)[ep] - 1
    cols = {
        "observation.state": rng.normal(size=(n, 4)).astype(np.float32),
        "observation.environment_state": rng.normal(size=(n, 2)).astype(np.float32),
        "action": rng.uniform(-1, 1, (n, 3)).astype(np.float32),
        "next.reward": (rng.uniform(size=n) < 0.2).astype(np.float32),
        "next.done": last,
        "next.success": last & (ep == 1),
        "timestamp": (fi / fps).astype(np.float32),
        "frame_index": fi.astype(np.int64),
        "episode_index": ep.astype(np.int64),
        "index": np.arange(n, dtype=np.int64),
        "task_index": np.zeros(n, dtype=np.int64),
    }
    feats = {k: {"dtype": str(v.dtype), "shape": [v.shape[1]] if v.ndim > 1 else [1], "names": None} for k, v in cols.items()}
    feats["observation.images.top"] = {"dtype": "video", "shape": [64, 64, 3], "names": ["height", "width", "channels"]}
    arrow = {
        k: (pa.FixedSizeListArray.from_arrays(pa.array(v.reshape(-1)), v.shape[1]) if v.ndim > 1 else pa.array(v))
        for k, v in cols.items()
    }
    table = pa.table(arrow)
    (root / "data" / "chunk-000").mkdir(parents=True)
    split = lengths[0] + lengths[1]
    pq.write_table(table.slice(split), root / "data" / "chunk-000" / "file-000.parquet")  # episode 2 first
    pq.write_table(table.slice(0, split), root / "data" / "chunk-000" / "file-001.parquet")
    info = {
        "codebase_version": "v3.0",
        "robot_type": "so101_follower",
        "total_episodes": len(lengths),
        "total_frames": n,
        "total_tasks": 1,
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": fps,
        "splits": {"train": f"0:{len(lengths)}"},
        "data_path": DATA_PATH,
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
        "features": feats,
    }
    (root / "meta").mkdir()
    (root / "meta" / "info.json").write_text(json.dumps(info))
    pq.write_table(pa.table({"task_index": [0], "task": ["pick the cube"]}), root / "meta" / "tasks.parquet")
    return cols, lengths


def test_a_foreign_lerobot_dataset_imports_with_decision_rows(tmp_path):
    cols, lengths = _write_foreign(tmp_path / "theirs")
    ds = _import(tmp_path / "theirs", tmp_path / "ours", chunk_len=4, replan_every=2, gamma=0.9)
    steps, dec = ds.steps(), ds.decisions()
    state = np.concatenate([cols["observation.state"], cols["observation.environment_state"]], 1)
    assert np.array_equal(steps.get(keys.STATE).numpy(), state)
    assert np.array_equal(steps.get(keys.ACTION).numpy(), cols["action"]) and torch.equal(
        steps.get(keys.TARGET), steps.get(keys.ACTION)
    )
    assert np.array_equal(steps.get(keys.REWARD).numpy()[:, 0], cols["next.reward"])
    assert ds.manifest["state_layout"] == [["observation.state", 4], ["observation.environment_state", 2]]
    assert ds.manifest["episodes"] == 3 and ds.success_rate() == pytest.approx(1 / 3)
    assert dec.shape[0] == sum(math.ceil(k / 2) for k in lengths)
    for e, n in enumerate(lengths):
        d = dec[dec.get(keys.EPISODE) == e]
        target = steps.get(keys.TARGET)[steps.get(keys.EPISODE) == e]
        r = steps.get(keys.REWARD)[steps.get(keys.EPISODE) == e].reshape(-1).double()
        assert d.get(keys.DECISION_T).tolist() == list(range(0, n, 2))
        assert d.get(keys.EXEC_LEN).tolist() == [min(2, n - t) for t in range(0, n, 2)]
        t = n - 1 if (n - 1) % 2 == 0 else n - 2  # the last decision: its window runs past the end
        assert torch.equal(d.get(keys.CHUNK)[-1], target[[min(t + j, n - 1) for j in range(4)]])
        assert torch.equal(d.get(keys.CHUNK)[1], target[2:6])
        rtg = sum(0.9**j * float(r[j]) for j in range(n))
        assert float(d.get(keys.RETURN_TO_GO)[0]) == pytest.approx(rtg, rel=1e-5)
        assert bool(d.get(keys.DONE_K)[-1]) and not bool(d.get(keys.DONE_K)[0])
        assert torch.equal(d.get(keys.NEXT_OBS)[0].get("state"), steps.get(keys.STATE)[steps.get(keys.EPISODE) == e][2])
    report = json.loads((ds.root / "import_report.json").read_text())
    assert any("observation.images.top" in x for x in report["dropped"])
    assert any("repeats the last one" in x for x in report["filled"])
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
    assert metrics["epochs"] == 2 and np.isfinite(metrics["val_loss"]) and (tmp_path / "critic" / "critic.pt").exists()


def test_side_data_of_an_edited_dataset_is_not_trusted(lift, tmp_path):
    root = tmp_path / "lerobot"
    _export(lift, root)
    for f in (root / "data").rglob("*.parquet"):  # another tool drops the last episode's frames
        t = pq.read_table(f)
        pq.write_table(t.filter(pa.compute.less(t.column("episode_index"), lift.num_episodes - 1)), f)
    back = _import(root, tmp_path / "back")
    assert back.num_episodes == lift.num_episodes - 1 and "sim_state" not in back.decisions().keys()
    assert any("side data" in x for x in json.loads((back.root / "import_report.json").read_text())["dropped"])


def test_mistakes_get_one_line_errors(lift, tmp_path):
    with pytest.raises(FileNotFoundError, match="no such folder"):
        import_dataset({"format": "lerobot", "path": str(tmp_path / "nowhere"), "out": str(tmp_path / "o")})
    with pytest.raises(FileNotFoundError, match="no meta/info.json"):
        import_dataset({"format": "lerobot", "path": str(tmp_path), "out": str(tmp_path / "o")})
    _write_foreign(tmp_path / "old")
    info = json.loads((tmp_path / "old" / "meta" / "info.json").read_text())
    (tmp_path / "old" / "meta" / "info.json").write_text(json.dumps({**info, "codebase_version": "v2.1"}))
    with pytest.raises(ValueError, match="v2.1.*convert"):
        import_dataset({"format": "lerobot", "path": str(tmp_path / "old"), "out": str(tmp_path / "o")})
    _write_foreign(tmp_path / "unrewarded")
    for f in (tmp_path / "unrewarded" / "data").rglob("*.parquet"):
        pq.write_table(pq.read_table(f).drop_columns(["next.reward"]), f)
    with pytest.raises(ValueError, match="no next.reward"):
        import_dataset({"format": "lerobot", "path": str(tmp_path / "unrewarded"), "out": str(tmp_path / "o")})
    with pytest.raises(ValueError, match=r"Invalid value 'rlds', expected one of \[lerobot, minari\]"):
        export_dataset({"dataset": str(lift.root), "format": "rlds", "out": str(tmp_path / "x")})
    _export(lift, tmp_path / "lerobot")
    with pytest.raises(ValueError, match="overwrite=true"):
        _export(lift, tmp_path / "lerobot")
    with pytest.raises(ValueError, match="not a LeRobot dataset"):
        _export(lift, tmp_path / "old" / "data", overwrite=True)


def test_the_entry_points_take_their_schema_and_refuse_an_unknown_key(lift, tmp_path, assert_same_tables, same_manifest):
    """``export_dataset`` / ``import_dataset`` take an ExportConfig / ImportConfig or a mapping of
    its fields; a key the schema lacks is refused up front, with the closest key."""
    with pytest.raises(ValueError, match="unknown key 'lerobot.fpss': did you mean 'lerobot.fps'"):
        _export(lift, tmp_path / "x", lerobot={"fpss": 30})
    with pytest.raises(ValueError, match="unknown key 'side_dat': did you mean 'side_data'"):
        _export(lift, tmp_path / "x", side_dat=False)
    assert not (tmp_path / "x").exists()
    with pytest.raises(ValueError, match="unknown key 'chunk_lenn': did you mean 'chunk_len'"):
        import_dataset({"format": "lerobot", "path": str(tmp_path / "x"), "out": str(tmp_path / "o"), "chunk_lenn": 16})
    with pytest.raises(ValueError, match="shard_episodes must be >= 1, got 0"):
        import_dataset({"format": "lerobot", "path": str(tmp_path / "x"), "out": str(tmp_path / "o"), "shard_episodes": 0})
    cfg = ExportConfig(
        dataset=str(lift.root),
        format=DataFormat.lerobot,
        out=str(tmp_path / "lerobot"),
        lerobot=LeRobotExportConfig(fps=30, task="lift the cube"),
    )
    summary = export_dataset(cfg)
    tasks = pq.read_table(tmp_path / "lerobot" / "meta" / "tasks.parquet")
    assert summary["episodes"] == lift.num_episodes and tasks.column("task").to_pylist() == ["lift the cube"]
    back = import_dataset(ImportConfig(format=DataFormat.lerobot, path=summary["out"], out=str(tmp_path / "back")))
    assert_same_tables(lift, EpisodeDataset.open(back))
    assert same_manifest(lift, EpisodeDataset.open(back))


def test_rerank_export_as_the_readme_spells_it(lift, tmp_path, assert_same_tables):
    """``rerank-export`` (``python -m rl.export``) from another folder; ``rerank-import`` runs as a
    command in test_minari.py (each command start costs seconds of imports, so one each). Nearly
    all of the command's time is that start (about 12 s of imports on an idle 2-core machine,
    against 0.2 s of export), which a loaded machine stretches many-fold: the timeout is a hang
    guard only."""
    cmd = [sys.executable, "-m", "rl.export", f"dataset={lift.root}", "format=lerobot", f"out={tmp_path / 'lerobot'}"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert f"lerobot dataset {tmp_path / 'lerobot'}: {lift.num_episodes} episodes" in r.stdout
    assert_same_tables(lift, _import(tmp_path / "lerobot", tmp_path / "back"))
