"""rerank-collect as a real subprocess: kill it mid-run, then resume."""

import os
import signal
import subprocess
import sys
import time

import torch

from rl import keys
from rl.data.dataset import EpisodeDataset
from rl.data.store import committed_shards


def _cmd(out, episodes):
    return [sys.executable, "-m", "rl.collect", "task=reach", f"episodes={episodes}", "workers=1", "envs_per_worker=2",
            "shard_episodes=2", f"out={out}", "progress=false", "hydra.run.dir=" + str(out) + "_hydra"]


def test_killed_collection_leaves_whole_episodes_and_resumes(tmp_path):
    out = tmp_path / "reach"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(_cmd(out, 30), env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    deadline = time.time() + 120
    while time.time() < deadline and len(committed_shards(out)) < 2:
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    shards = committed_shards(out)
    assert len(shards) >= 2, "collection produced no shard before the deadline"
    partial = EpisodeDataset.open(out)
    n_partial = partial.num_episodes
    assert 0 < n_partial < 30
    steps = partial.steps()
    # every committed episode is whole: it ends with done
    for ep in torch.unique(steps[keys.EPISODE]).tolist():
        rows = steps[steps[keys.EPISODE] == ep]
        assert bool(rows["next", "done"][torch.argmax(rows[keys.STEP])])
    done = subprocess.run(_cmd(out, 30), env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    full = EpisodeDataset.open(out)
    assert sorted(full.episode_ids()) == list(range(30)), "resume must add exactly the missing episodes"
    assert full.manifest["episodes"] == 30


def test_unknown_task_lists_valid_options(tmp_path):
    r = subprocess.run([sys.executable, "-m", "rl.collect", "task=juggle", f"out={tmp_path}/x", "episodes=1"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode != 0
    assert "lift_cube" in r.stderr + r.stdout and "reach" in r.stderr + r.stdout


def test_two_workers_collect_every_episode_once(tmp_path):
    from rl.collect import collect

    out = tmp_path / "two"
    cfg = {"task": {"name": "reach", "shaped_reward": False},
           "policy": {"name": "scripted", "_target_": "rl.policies.scripted.make_scripted", "task_name": "reach",
                      "noise": 1.0, "chunk_len": 16},
           "episodes": 12, "workers": 2, "envs_per_worker": 3, "variant_set": "seen", "out": str(out), "seed": 0,
           "gamma": 0.99, "replan_every": 8, "shard_episodes": 2, "progress": False}
    collect(cfg)
    ds = EpisodeDataset.open(out)
    assert sorted(ds.episode_ids()) == list(range(12))
    assert ds.manifest["episodes"] == 12 and ds.manifest["env_steps"] == ds.steps().shape[0]
    assert {m for m in (s.name[:3] for s in committed_shards(out))} == {"w00", "w01"}  # both workers committed


def _two_worker_cfg(out, worker_start):
    return {"task": {"name": "reach", "shaped_reward": False},
            "policy": {"name": "scripted", "_target_": "rl.policies.scripted.make_scripted", "task_name": "reach",
                       "noise": 1.0, "chunk_len": 16},
            "episodes": 8, "workers": 2, "envs_per_worker": 2, "variant_set": "seen", "out": str(out), "seed": 3,
            "gamma": 0.99, "replan_every": 8, "shard_episodes": 2, "progress": False, "worker_start": worker_start}


def test_forked_and_spawned_workers_record_the_same_episodes(tmp_path):
    from rl.collect import collect

    tables = {}
    for method in ("fork", "spawn"):
        ds = EpisodeDataset.open(collect(_two_worker_cfg(tmp_path / method, method)))
        steps = ds.steps()
        order = torch.argsort(steps[keys.EPISODE] * 10_000 + steps[keys.STEP])
        tables[method] = steps[order]
    a, b = tables["fork"], tables["spawn"]
    assert a.shape == b.shape and a.shape[0] > 0
    for key in (keys.EPISODE, keys.STEP, "action", ("next", "reward"), ("observation", "state")):
        assert torch.equal(a[key], b[key]), f"{key} differs between forked and spawned workers"


def test_an_unknown_worker_start_method_is_named(tmp_path):
    import pytest

    from rl.collect import collect

    with pytest.raises(ValueError, match="start_method 'thread'.*choose one of"):
        collect(_two_worker_cfg(tmp_path / "x", "thread"))
