"""The Ray backend on a real local Ray runtime (``ray.init(num_cpus=2)``): the same dataset as the
local backend, tensor for tensor; a Ray worker SIGKILLed mid-collection retried into an exact,
duplicate-free dataset; ``rerank-eval``'s config with ``backend=ray`` gives the local backend's
report figures. (The commands themselves run on Ray in tests/rl/data/test_ray_cluster.py and in
CI's installed-package run, ``rerank-demo backend=ray``.)"""

import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

import pytest
import ray
import torch

from rl import keys
from rl.data.dataset import EpisodeDataset
from rl.data.ray_pool import check_ray_config, materialise_files, ship_files
from rl.data.store import committed_shards, read_meta

#: one xdist worker runs every Ray test in turn: two Ray runtimes at once would share the machine's ports and CPUs
pytestmark = pytest.mark.xdist_group("ray")

EPISODES = 24
HANG_GUARD_S = 900  # a kill test waits for its event this long at most: far above a loaded machine's minutes


def _lift_cfg(out, workers: int, envs_per_worker: int, backend: str = "local", episodes: int = EPISODES) -> dict:
    return {
        "task": {"name": "lift_cube", "shaped_reward": False},
        "policy": {
            "name": "scripted",
            "_target_": "rl.policies.scripted.make_scripted",
            "task_name": "lift_cube",
            "noise": 1.0,
            "chunk_len": 16,
        },
        "episodes": episodes,
        "workers": workers,
        "envs_per_worker": envs_per_worker,
        "variant_set": "seen",
        "out": str(out),
        "seed": 3,
        "gamma": 0.99,
        "replan_every": 8,
        "shard_episodes": 2,
        "progress": False,
        "backend": backend,
        "ray": {"max_retries": 3},
    }


def assert_same_tables(a: EpisodeDataset, b: EpisodeDataset) -> None:
    for table in ("steps", "decisions"):
        ta, tb = getattr(a, table)(), getattr(b, table)()
        assert ta.shape == tb.shape, f"{table}: {ta.shape} vs {tb.shape}"
        assert sorted(map(str, ta.keys(True, True))) == sorted(map(str, tb.keys(True, True)))
        for key in ta.keys(True, True):
            assert torch.equal(ta[key], tb[key]), f"{table} {key} differs"


# ----------------------------------------------------------------------------- without a runtime
def test_ray_settings_are_checked_with_the_valid_choices_in_the_message():
    with pytest.raises(ValueError, match="HOST:PORT"):
        check_ray_config({"address": "my-head-node"})
    with pytest.raises(ValueError, match="unknown ray settings \\['num_gpu'\\]"):
        check_ray_config({"num_gpu": 1})
    with pytest.raises(ValueError, match="ray start --num-cpus"):
        check_ray_config({"address": "auto", "num_cpus": 4})
    assert check_ray_config({"address": "10.0.0.1:6379"}).max_retries == 3


def test_without_ray_installed_the_error_says_how_to_install_it(monkeypatch):
    from rl.data.ray_pool import ray_runtime

    monkeypatch.setitem(sys.modules, "ray", None)  # what `import ray` sees where Ray is not installed
    with pytest.raises(ImportError, match=r"pip install -e '\.\[ray\]'"):
        with ray_runtime({}):
            pass


def test_bad_backend_is_refused_before_any_work(tmp_path):
    import dataclasses

    from rl.config import typed
    from rl.data.collection import collect
    from rl.data.config import CollectConfig

    with pytest.raises(
        ValueError, match=r"Invalid value 'dask', expected one of \[local, ray\]"
    ):  # a mapping: the schema's check
        collect({**_lift_cfg(tmp_path / "d", 1, 2), "backend": "dask"})
    cfg = dataclasses.replace(typed(CollectConfig, _lift_cfg(tmp_path / "d", 1, 2)), backend="dask")  # a hand-built typed config
    with pytest.raises(ValueError, match="backend must be 'local' .* or 'ray'"):
        collect(cfg)
    assert not (tmp_path / "d").exists()


def test_checkpoints_travel_by_object_store_and_land_once_per_node(tmp_path):
    ckpt = tmp_path / "critic.pt"
    ckpt.write_bytes(b"weights" * 100)
    store: dict[int, bytes] = {}

    def put(data: bytes) -> int:
        store[len(store)] = data
        return len(store) - 1

    args = (
        {
            "policy": {"critic_path": str(ckpt), "base": {"checkpoint": str(ckpt)}, "name": "reranked"},
            "out": str(tmp_path / "not-a-file"),
        },
    )
    shipped = ship_files(args, put)
    assert len(store) == 1, "one file named twice is shipped once"
    assert shipped[0]["out"] == str(tmp_path / "not-a-file")  # not a file: left as it is
    local = materialise_files(shipped, store.__getitem__)
    path = Path(local[0]["policy"]["critic_path"])
    assert path != ckpt and path.read_bytes() == ckpt.read_bytes() and path.name == "critic.pt"
    assert local[0]["policy"]["base"]["checkpoint"] == str(path)


# ----------------------------------------------------------------------------- a local Ray runtime
@pytest.fixture(scope="module")
def local_ray():
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The local backend's dataset, one worker in-process (no fork next to a Ray runtime)."""
    from rl.data.collection import collect

    return EpisodeDataset.open(collect(_lift_cfg(tmp_path_factory.mktemp("local") / "d", workers=1, envs_per_worker=3)))


@pytest.mark.slow  # left out of the default run; .ci/run runs it (-m slow)
def test_the_ray_backend_collects_the_local_dataset_tensor_for_tensor(local_ray, reference, tmp_path):
    from rl.data.collection import collect

    out = collect(_lift_cfg(tmp_path / "ray", workers=2, envs_per_worker=4, backend="ray"))
    got = EpisodeDataset.open(out)
    assert got.episode_ids() == list(range(EPISODES)) and got.manifest["episodes"] == EPISODES
    assert_same_tables(got, reference)
    metas = [read_meta(s) for s in committed_shards(out)]
    assert {m["worker"] for m in metas} == {0, 1} and all(m["node"] for m in metas), "shards name their Ray node"


def test_a_worker_no_node_can_host_is_refused_before_any_task(local_ray, tmp_path):
    from rl.data.collection import collect

    cfg = _lift_cfg(tmp_path / "d", workers=2, envs_per_worker=2, backend="ray")
    with pytest.raises(ValueError, match=r"no node of the Ray cluster can host a worker asking for \{'gpu_sim': 1.0\}"):
        collect({**cfg, "ray": {"resources_per_worker": {"gpu_sim": 1}}})
    with pytest.raises(ValueError, match=r"asking for \{'CPU': 64.0\}"):
        collect({**cfg, "ray": {"cpus_per_worker": 64}})
    assert not committed_shards(tmp_path / "d")


def test_a_workers_own_error_reaches_the_driver_as_that_error(local_ray, tmp_path):
    from rl.data.collection import collect

    cfg = _lift_cfg(tmp_path / "d", workers=2, envs_per_worker=2, backend="ray")
    with pytest.raises(ValueError, match="noise must be >= 0, got -1.0"):  # raised in the Ray worker, not retried
        collect({**cfg, "policy": {**cfg["policy"], "noise": -1.0}})
    assert not committed_shards(tmp_path / "d")


def _worker_pids(name: str) -> list[int]:
    pids = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                cmdline = Path(f"/proc/{entry}/cmdline").read_bytes().decode(errors="replace")
            except OSError:
                continue
            if cmdline.startswith(f"ray::{name}"):
                pids.append(int(entry))
    return pids


def _stop_if_running(pid: int, name: str) -> bool:
    """SIGSTOP ``pid`` and keep it stopped if it is still running the Ray task ``name`` (a stopped
    process cannot finish its task, so its title holds); else let it go on."""
    try:
        os.kill(pid, signal.SIGSTOP)
        running = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").startswith(f"ray::{name}")
    except (ProcessLookupError, OSError):
        return False
    if not running:
        os.kill(pid, signal.SIGCONT)
    return running


@pytest.mark.slow  # left out of the default run; .ci/run runs it (-m slow)
@pytest.mark.parametrize("shared_filesystem", [False, True], ids=["driver-commits", "workers-commit"])
def test_a_ray_worker_killed_mid_collection_is_retried_into_an_exact_dataset(local_ray, reference, tmp_path, shared_filesystem):
    """The kill lands on observed events, never after a delay: a shard committed on disk, and a
    worker process seen running its collection task (stopped, checked, then killed). Should the
    driver lag so far that one worker finishes before the first commit, the other is held stopped
    until a shard is committed, so that a worker is killed mid-task whatever the machine's load."""
    from rl.data.collection import collect

    out = tmp_path / "killed"
    task = "chunk_rerank_collection"
    killed: list[int] = []
    finished = threading.Event()

    def kill_one_worker_after_the_first_commit() -> None:
        deadline = time.monotonic() + HANG_GUARD_S  # a hang guard only
        seen: set[int] = set()
        held = None  # the last worker still running, stopped until a shard is committed
        while not killed and not finished.is_set() and time.monotonic() < deadline:
            running = _worker_pids(task)
            seen.update(running)
            if committed_shards(out):
                victim = held if held is not None else next((p for p in running if _stop_if_running(p, task)), None)
                if victim is not None:
                    os.kill(victim, signal.SIGKILL)
                    killed.append(victim)
            elif held is None and len(seen) >= 2 and len(running) == 1 and _stop_if_running(running[0], task):
                held = running[0]
            time.sleep(0.05)
        if held is not None and not killed:  # the hang guard ran out: let the held worker go on
            os.kill(held, signal.SIGCONT)

    killer = threading.Thread(target=kill_one_worker_after_the_first_commit, daemon=True)
    killer.start()
    cfg = _lift_cfg(out, workers=2, envs_per_worker=2, backend="ray")
    try:
        collect({**cfg, "ray": {**cfg["ray"], "shared_filesystem": shared_filesystem}})
    finally:
        finished.set()
        killer.join()
    assert killed, (
        "the collection finished before any worker was seen running after a commit: the driver "
        f"committed {len(committed_shards(out))} shards only after its workers were done"
    )
    got = EpisodeDataset.open(out)
    assert got.episode_ids() == list(range(EPISODES)), "each episode exactly once"
    steps = got.steps()
    for ep in range(EPISODES):  # every episode whole: steps 0..n-1, ending done
        rows = steps[steps[keys.EPISODE] == ep]
        assert rows[keys.STEP].tolist() == list(range(rows.shape[0])) and bool(rows["next", "done"][-1])
    assert_same_tables(got, reference)
    assert not [p for p in (out / "shards").iterdir() if p.name.startswith(".")], "no half-written shard left"


@pytest.mark.parametrize("every, per", [(0.0, "episode"), (1e9, "shard")], ids=["each-episode", "interval-past-the-run"])
def test_the_ray_bar_counts_episodes_as_workers_finish_them_not_only_per_shard(local_ray, tmp_path, monkeypatch, every, per):
    """``ray.progress_every_s: 0``: the bar moves by one for every episode, as on the local backend;
    an interval longer than the run: a worker reports before each of its shards, so the bar moves
    once per shard. Either way it counts each episode once."""
    import tqdm

    from rl.data.collection import collect

    updates: list[int] = []

    class RecordingBar(tqdm.tqdm):
        def update(self, n=1):
            updates.append(int(n))
            return super().update(n)

    monkeypatch.setattr(tqdm, "tqdm", RecordingBar)  # the collector imports its bar when it draws one
    episodes, shard_episodes = 12, 4
    cfg = {
        "task": {"name": "reach", "shaped_reward": False},
        "policy": {
            "name": "scripted",
            "_target_": "rl.policies.scripted.make_scripted",
            "task_name": "reach",
            "noise": 1.0,
            "chunk_len": 16,
        },
        "episodes": episodes,
        "workers": 2,
        "envs_per_worker": 2,
        "variant_set": "seen",
        "out": str(tmp_path / "d"),
        "seed": 3,
        "gamma": 0.99,
        "replan_every": 8,
        "shard_episodes": shard_episodes,
        "progress": True,
        "backend": "ray",
        "ray": {"progress_every_s": every},
    }
    out = collect(cfg)
    shards = [len(read_meta(s)["episodes"]) for s in committed_shards(out)]
    assert sum(updates) == episodes == sum(shards)
    if per == "episode":
        assert updates == [1] * episodes
    else:
        assert sorted(updates) == sorted(shards) and len(shards) > 2


# ----------------------------------------------------------------------------- rerank-eval backend=ray
@pytest.mark.slow  # left out of the default run; .ci/run runs it (-m slow)
def test_rerank_eval_backend_ray_reports_the_local_figures(local_ray, reference, tmp_path):
    from rl.critics.fit import train_critic_from_config

    critic, _ = train_critic_from_config(
        {
            "critic": {"name": "mc", "epochs": 2, "ensemble_size": 2, "hidden_sizes": [32, 32]},
            "dataset": str(reference.root),
            "within_state": {"states": 0},
            "split_by": "episode",
            "val_fraction": 0.25,
            "logger": "none",
            "progress": False,
            "torch_threads": 1,
            "out": str(tmp_path / "critic"),
        }
    )
    from rl.cli import compose
    from rerank.evaluate import evaluate

    reports = {}
    for backend in ("local", "ray"):  # the commands' composed configs; Ray: this module's runtime, its workers warm
        out = tmp_path / backend
        evaluate(
            compose(
                "evaluate",
                [
                    "task=lift_cube",
                    f"critic_path={critic}",
                    "episodes=4",
                    "n=[2]",
                    "oracle_samples=2",
                    "modes=[online,offline,branched]",
                    "branched.states=2",
                    "branched.n=3",
                    "branched.rollouts=1",
                    "workers=2",
                    "envs_per_worker=2",
                    f"out={out}",
                    "progress=false",
                    f"backend={backend}",
                ],
            )
        )
        reports[backend] = json.loads((out / "report.json").read_text())
    for section in ("online", "offline", "offline_by_critic", "branched", "branched_by_critic", "hashes"):
        assert reports["local"][section] == reports["ray"][section], f"{section} differs between backends"
    assert reports["ray"]["config"]["backend"] == "ray" and reports["ray"]["online"]["pairing"]["paired"]
