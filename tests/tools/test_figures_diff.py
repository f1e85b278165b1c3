"""tools/figures_diff.py's normaliser, digests and diff (no command is run here)."""

import importlib.util
import json
import math
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[2]


def _load():
    spec = importlib.util.spec_from_file_location("figures_diff", ROOT / "tools" / "figures_diff.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


fd = _load()


@pytest.mark.parametrize(
    "key",
    [
        "train_time_s",
        "wall_time_s",
        "train_samples_per_s",
        "collect_seconds",
        "seconds",
        "elapsed",
        "created",
        "hostname",
        "pid",
        "torch_version",
        "package_version",
        "stepsPerS",
        "time",
    ],
)
def test_run_dependent_keys_are_normalised(key):
    assert fd.Normaliser({}).key_is_run_dependent(key, 1.5)


@pytest.mark.parametrize(
    "key",
    [
        "val_mse",
        "success_rate",
        "states",
        "n_states",
        "episodes",
        "steps",
        "spearman",
        "schema_version",
        "format_version",
        "timesteps",
        "sim_state",
        "max_episode_steps",
        "time_dim",
        "time_sampling",
    ],
)
def test_result_keys_are_kept(key):
    assert not fd.Normaliser({}).key_is_run_dependent(key, 1.5)


def test_only_scalars_are_normalised():
    norm = fd.Normaliser({})
    digest = fd.tensor_digest(torch.zeros(3))
    assert norm.key_is_run_dependent("times", [0.1, 0.2])
    assert not norm.key_is_run_dependent("net.time_proj.weight", digest)  # a flow's weights
    assert not norm.key_is_run_dependent("timestamp", {"min": [0.0], "max": [3.9]})  # LeRobot's per-frame statistics
    assert norm.key_is_run_dependent("timestamp", 1766541339.2)
    assert norm.key_is_run_dependent("version", "18.1.0")  # an installed library's
    assert not norm.key_is_run_dependent("version", 1)  # a format's


def test_values_are_normalised_and_numbers_kept_exact():
    norm = fd.Normaliser({"/tmp/fd_x/work": "<work>", "/tmp/fd_x": "<tmp>"}, host="", masked=set())
    got = norm.value(
        {
            "train_time_s": 12.3,
            "spearman": 0.1 + 0.2,
            "out": "/tmp/fd_x/work/runs/a",
            "log": "/tmp/fd_x/logs",
            "run_dir": "outputs/train_critic/mc/2026-12-24_01-55-39",
            "obj": "<Foo at 0x7f3a2b1c9d00>",
            "nested": [{"collect_seconds": 1.0, "n": 3}],
            "nan": float("nan"),
            "inf": -math.inf,
        }
    )
    assert got == {
        "train_time_s": fd.PLACEHOLDER,
        "spearman": 0.30000000000000004,
        "out": "<work>/runs/a",
        "log": "<tmp>/logs",
        "run_dir": "outputs/train_critic/mc/<datetime>",
        "obj": "<Foo at <address>>",
        "nested": [{"collect_seconds": fd.PLACEHOLDER, "n": 3}],
        "nan": "NaN",
        "inf": "-Infinity",
    }
    assert norm.masked == {"train_time_s", "collect_seconds"}


def test_the_host_name_is_replaced_in_strings():
    assert fd.Normaliser({}, host="box-1234").text("ran on box-1234:29500") == "ran on <host>:29500"


def _figures(files):
    return {"meta": {}, "files": files}


def test_diff_is_identical_only_for_equal_values():
    a = {"r/report.json": {"success": [0.5, 0.25], "n": 3}, "d/": {"obs": "float32 [2] sha256:ab"}}
    same = fd.diff(_figures(a), _figures(json.loads(json.dumps(a))))
    assert same["identical"] and same["differences"] == [] and same["files"] == 2 and same["values"] == 4


def test_diff_reports_a_last_bit_change_a_type_change_and_a_missing_file():
    before = {"r/report.json": {"success": [0.5, 0.25], "n": 3, "flag": True}, "gone.json": {"x": 1}}
    after = {"r/report.json": {"success": [0.5, math.nextafter(0.25, 1)], "n": 3.0, "flag": 1}, "new.json": {"x": 1}}
    result = fd.diff(_figures(before), _figures(after))
    assert not result["identical"]
    keys = {(d["file"], d["key"]) for d in result["differences"]}
    assert keys == {
        ("r/report.json", "success[1]"),
        ("r/report.json", "n"),
        ("r/report.json", "flag"),
        ("gone.json", ""),
        ("new.json", ""),
    }
    assert result["differing_files"]["r/report.json"] == 3


def test_diff_reports_lists_of_different_lengths():
    result = fd.diff(_figures({"f": {"xs": [1, 2]}}), _figures({"f": {"xs": [1, 2, 3]}}))
    assert result["differences"] == [{"file": "f", "key": "xs", "before": [1, 2], "after": [1, 2, 3]}]


def test_tensor_digests_see_one_element_and_the_dtype():
    t = torch.arange(6, dtype=torch.float32).reshape(2, 3)
    u = t.clone()
    u[1, 2] = torch.nextafter(u[1, 2], torch.tensor(6.0))  # the next float32
    assert fd.tensor_digest(t) == fd.tensor_digest(t.clone())
    assert fd.tensor_digest(t) != fd.tensor_digest(u)
    assert fd.tensor_digest(t) != fd.tensor_digest(t.double())
    assert fd.tensor_digest(torch.tensor(1.5)).startswith("float32 [] sha256:")  # a scalar
    assert fd.tensor_digest(torch.tensor([True, False])) != fd.tensor_digest(torch.tensor([True, True]))


def test_a_shard_is_named_by_its_episodes(tmp_path):
    shard = tmp_path / "data" / "shards" / "w00-e0000002-f7076439"
    shard.mkdir(parents=True)
    (shard / "meta.json").write_text(json.dumps({"episodes": [2, 3, 0, 1]}))
    assert fd.record_path(shard / "meta.json", tmp_path) == "data/shards/shard[0,1,2,3]/meta.json"


def test_every_command_has_toy_sizes():
    commands = fd.plan()
    sections = {c.section for c in commands}
    assert set(fd.MORE_SECTIONS) <= sections and "The pipeline" in sections
    for c in commands:
        words = set(c.argv)
        assert not words & {"episodes=3000", "episodes=1000", "episodes=400", "30000", "envs_per_worker=128"}, c.line
        if c.argv[1].endswith("estimate_within_state.py") and c.folder != fd.README_FOLDER:
            assert c.argv[c.argv.index("--states") + 1] == "2", c.argv


def test_printed_json_is_found_whole_or_by_line():
    assert fd._stdout_json('{\n "ratio": 0.9\n}\n') == {"ratio": 0.9}
    mixed = 'within-state ranking: none\n{"states": 80, "spearman": NaN}\nwritten: runs/x\n'
    got = fd._stdout_json(mixed)
    assert len(got) == 1 and got[0]["states"] == 80 and math.isnan(got[0]["spearman"])
    assert fd._stdout_json("torch threads: 1\ncheckpoint: runs/x/critic.pt\n") is None


def test_diff_says_when_the_commands_differ():
    files = {"f": {"x": 1}}
    ran = {"section": "The pipeline", "folder": "readme", "line": "rerank-collect", "argv": ["episodes=12"]}
    before = {"meta": {"commands": [ran]}, "files": files}
    after = {"meta": {"commands": [{**ran, "argv": ["episodes=6"]}]}, "files": files}
    assert fd.diff(before, before)["same_commands"] and fd.diff(before, after)["identical"]
    assert not fd.diff(before, after)["same_commands"]


def test_hashes_over_a_manifest_are_normalised_and_digests_of_results_kept():
    norm = fd.Normaliser({}, host="", masked=set())
    got = norm.value(
        {
            "dataset_hash": "aafce3c50f2a8d84",
            "hashes": {"critic": "91ba507e3c1fc2d2", "extra_0": "random"},
            "key": "base#0",
            "start_digest": "f48c4799461a9ad6",
            "episode": 3,
        }
    )
    assert got == {
        "dataset_hash": fd.PLACEHOLDER,
        "hashes": {"critic": fd.PLACEHOLDER, "extra_0": "random"},
        "key": "base#0",
        "start_digest": "f48c4799461a9ad6",
        "episode": 3,
    }
    assert norm.masked == {"dataset_hash", "hashes.critic"}


def test_a_decision_cache_is_named_by_its_columns_and_sources(tmp_path):
    cache = tmp_path / "data" / "lift" / "cache" / "decisions-c8622699d1360e19"
    cache.mkdir(parents=True)
    about = {"key": "c8622699d1360e19", "columns": [["chunk"], ["episode"]], "sources": ["/tmp/x/data/lift", "/tmp/x/data/flow"]}
    (cache / "cache.json").write_text(json.dumps(about))
    name = fd.record_path(cache, tmp_path)
    assert name.startswith("data/lift/cache/decisions[2 columns ") and name.endswith("; lift+flow]")
    (cache / "cache.json").write_text(json.dumps({**about, "key": "0000000000000000"}))
    assert fd.record_path(cache, tmp_path) == name
    (cache / "cache.json").write_text(json.dumps({**about, "columns": [["chunk"]]}))
    assert fd.record_path(cache, tmp_path) != name


def test_a_checkpoint_puts_the_working_folder_back_as_the_last_command_left_it(tmp_path):
    state, work = tmp_path / "state", tmp_path / "state" / "work"
    (work / "runs").mkdir(parents=True)
    (work / "runs" / "metrics.json").write_text('{"r2": 0.5}')
    (work / "data.bin").write_bytes(b"\x00\x01")
    (work / "link").symlink_to("runs")
    identity = {"source": None, "commit": "abc", "commands": [["rerank-collect"], ["rerank-eval"]]}
    fd.save_checkpoint(state, work, fd.Progress(identity, done=1, seconds=2.0, printed={}))
    (work / "runs" / "metrics.json").write_text('{"r2": 0.75}')  # the next command rewrites a file in place, then dies
    (work / "partial.json").write_text("{")
    progress = fd.load_checkpoint(state, work, identity)
    assert (progress.done, progress.resumes) == (1, 1)
    assert (work / "runs" / "metrics.json").read_text() == '{"r2": 0.5}' and not (work / "partial.json").exists()
    assert (work / "link").is_symlink() and (work / "data.bin").read_bytes() == b"\x00\x01"
    (work / "runs" / "metrics.json").write_text('{"r2": 0.75}')
    fd.save_checkpoint(state, work, fd.Progress(identity, done=2, printed={}))
    kept = state / fd.CHECKPOINT / "work"
    assert (kept / "runs" / "metrics.json").read_text() == '{"r2": 0.75}'
    with pytest.raises(SystemExit, match="other code or commands"):
        fd.load_checkpoint(state, work, {**identity, "commit": "def"})


def test_a_fresh_state_starts_from_the_first_command(tmp_path):
    progress = fd.load_checkpoint(tmp_path, tmp_path / "work", {"commands": []})
    assert progress.done == 0 and progress.printed == {}
