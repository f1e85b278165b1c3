"""rerank-collect as a real subprocess: kill it mid-run, then resume."""

import os
import signal
import subprocess
import sys
import time

import pytest
import torch

from rl import keys
from rl.data.dataset import EpisodeDataset
from rl.data.store import committed_shards
from tests.interrupting import HANG_GUARD_S, SIGNAL_IDS, SIGNALS, bar_count, said, signal_on_stderr, start


def _lift_cfg(out, episodes, workers, envs_per_worker, seed=5):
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
        "seed": seed,
        "gamma": 0.99,
        "replan_every": 8,
        "shard_episodes": 2,
        "progress": False,
    }


def _cmd(out, episodes, workers=1, envs_per_worker=3, seed=5):
    return [
        sys.executable,
        "-m",
        "rl.collect",
        "task=lift_cube",
        f"episodes={episodes}",
        f"workers={workers}",
        f"envs_per_worker={envs_per_worker}",
        "shard_episodes=2",
        f"seed={seed}",
        f"out={out}",
        "progress=false",
        "hydra.run.dir=" + str(out) + "_hydra",
    ]


def _assert_same_tables(a: EpisodeDataset, b: EpisodeDataset) -> None:
    for table in ("steps", "decisions"):
        ta, tb = getattr(a, table)(), getattr(b, table)()
        assert ta.shape == tb.shape, f"{table}: {ta.shape} vs {tb.shape}"
        names = sorted(map(str, ta.keys(True, True)))
        assert names == sorted(map(str, tb.keys(True, True)))
        for key in ta.keys(True, True):
            assert torch.equal(ta[key], tb[key]), f"{table} {key} differs"


@pytest.mark.slow  # left out of the default run; .ci/run runs it (-m slow)
def test_a_collection_killed_at_random_moments_resumes_into_the_uninterrupted_dataset(tmp_path):
    import random

    from rl.data.collection import collect

    episodes = 40
    # the reference: uninterrupted, in-process, with another worker count and batch size
    reference = EpisodeDataset.open(collect(_lift_cfg(tmp_path / "reference", episodes, workers=2, envs_per_worker=4)))
    out = tmp_path / "killed"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    rng = random.Random(0)
    counts = []
    for _ in range(3):  # three runs SIGKILLed at random moments, each resuming the last
        proc = subprocess.Popen(
            _cmd(out, episodes), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, start_new_session=True
        )
        # kill it after a random number (1-3) of this run's commits and a random moment more, so
        # that a kill lands while shards are written and while episodes are simulated, never after the end
        target = len(committed_shards(out)) + rng.randint(1, 3)
        deadline = time.time() + 120
        while time.time() < deadline and len(committed_shards(out)) < target and proc.poll() is None:
            time.sleep(0.02)
        time.sleep(rng.uniform(0.0, 0.2))
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        partial = EpisodeDataset.open(out)
        counts.append(partial.num_episodes)
        steps = partial.steps()
        for ep in torch.unique(steps[keys.EPISODE]).tolist():  # every committed episode is whole
            rows = steps[steps[keys.EPISODE] == ep]
            assert bool(rows["next", "done"][-1]) and rows[keys.STEP].tolist() == list(range(rows.shape[0]))
    assert counts == sorted(counts) and 0 < counts[0] and counts[-1] < episodes, counts
    done = subprocess.run(_cmd(out, episodes), env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    resumed = EpisodeDataset.open(out)
    assert resumed.episode_ids() == list(range(episodes)), "resume must add exactly the missing episodes"
    assert resumed.manifest["episodes"] == episodes
    _assert_same_tables(resumed, reference)


def test_every_episode_simulated_the_variant_its_row_names(tmp_path):
    import numpy as np

    from rl.data.collection import collect
    from rl.data.rollout import episode_spec
    from rl.envs.lift_cube import LiftCubeSim

    ds = EpisodeDataset.open(collect(_lift_cfg(tmp_path / "v", 24, workers=1, envs_per_worker=5)))
    steps = ds.steps()
    layout = dict(LiftCubeSim.state_layout)
    start = sum(n for name, n in LiftCubeSim.state_layout[: [b for b, _ in LiftCubeSim.state_layout].index("cube_half_size")])
    assert layout["cube_half_size"] == 1
    variants_seen = set()
    for ep in range(24):
        rows = steps[steps[keys.EPISODE] == ep]
        vid = int(rows[keys.VARIANT][0])
        spec = episode_spec("lift_cube", "seen", 5, ep)
        assert vid == spec.variant, "the variant column is the episode's requested variant"
        variant = LiftCubeSim.variant_by_id(vid)
        half = rows[keys.STATE][:, start]
        assert torch.all(half == torch.tensor(variant.params["half_size"], dtype=torch.float32))
        variants_seen.add(vid)
        if ep < 6:  # replaying the recorded commands in a sim of that variant retraces the episode exactly,
            sim = LiftCubeSim()  # which it would not with another cube mass or friction
            sim.reset(variant, spec.seed)
            for t in range(rows.shape[0]):
                assert np.array_equal(sim.state().astype(np.float32), rows[keys.STATE][t].numpy()), (ep, t)
                sim.step(rows[keys.ACTION][t].double().numpy())
    assert len(variants_seen) >= 4


def test_unknown_task_lists_valid_options(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "rl.collect", "task=juggle", f"out={tmp_path}/x", "episodes=1"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode != 0
    assert "lift_cube" in r.stderr + r.stdout and "reach" in r.stderr + r.stdout


def test_two_workers_collect_every_episode_once(tmp_path):
    from rl.data.collection import collect

    out = tmp_path / "two"
    cfg = {
        "task": {"name": "reach", "shaped_reward": False},
        "policy": {
            "name": "scripted",
            "_target_": "rl.policies.scripted.make_scripted",
            "task_name": "reach",
            "noise": 1.0,
            "chunk_len": 16,
        },
        "episodes": 12,
        "workers": 2,
        "envs_per_worker": 3,
        "variant_set": "seen",
        "out": str(out),
        "seed": 0,
        "gamma": 0.99,
        "replan_every": 8,
        "shard_episodes": 2,
        "progress": False,
    }
    collect(cfg)
    ds = EpisodeDataset.open(out)
    assert sorted(ds.episode_ids()) == list(range(12))
    assert ds.manifest["episodes"] == 12 and ds.manifest["env_steps"] == ds.steps().shape[0]
    assert {m for m in (s.name[:3] for s in committed_shards(out))} == {"w00", "w01"}  # both workers committed


def _two_worker_cfg(out, worker_start):
    return {
        "task": {"name": "reach", "shaped_reward": False},
        "policy": {
            "name": "scripted",
            "_target_": "rl.policies.scripted.make_scripted",
            "task_name": "reach",
            "noise": 1.0,
            "chunk_len": 16,
        },
        "episodes": 8,
        "workers": 2,
        "envs_per_worker": 2,
        "variant_set": "seen",
        "out": str(out),
        "seed": 3,
        "gamma": 0.99,
        "replan_every": 8,
        "shard_episodes": 2,
        "progress": False,
        "worker_start": worker_start,
    }


def test_forked_and_spawned_workers_record_the_same_episodes(tmp_path):
    from rl.data.collection import collect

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
    import dataclasses

    import pytest

    from rl.config import typed
    from rl.data.collection import collect
    from rl.data.config import CollectConfig

    # a mapping is typed first: the schema names the choices
    with pytest.raises(ValueError, match=r"Invalid value 'thread', expected one of \[auto, fork, spawn\]"):
        collect(_two_worker_cfg(tmp_path / "x", "thread"))
    # a typed config built by hand (a constructor checks no enum): the worker pool names them
    cfg = dataclasses.replace(typed(CollectConfig, _two_worker_cfg(tmp_path / "x", "auto")), worker_start="thread")
    with pytest.raises(ValueError, match="start_method 'thread'.*choose one of"):
        collect(cfg)


# ----------------------------------------------------------------------------- interrupts (SIGINT, SIGTERM)
REACH_EPISODES = 40


def _reach_cfg(out, workers: int, envs_per_worker: int) -> dict:
    return {
        "task": {"name": "reach", "shaped_reward": False},
        "policy": {
            "name": "scripted",
            "_target_": "rl.policies.scripted.make_scripted",
            "task_name": "reach",
            "noise": 1.0,
            "chunk_len": 16,
        },
        "episodes": REACH_EPISODES,
        "workers": workers,
        "envs_per_worker": envs_per_worker,
        "variant_set": "seen",
        "out": str(out),
        "seed": 7,
        "gamma": 0.99,
        "replan_every": 8,
        "shard_episodes": 5,
        "progress": False,
    }


def _reach_cmd(out) -> list[str]:
    """rerank-collect as a person runs it, bar and all; shards of 5 while the bar counts single episodes."""
    return [
        sys.executable,
        "-m",
        "rl.collect",
        "task=reach",
        f"episodes={REACH_EPISODES}",
        "workers=2",
        "envs_per_worker=2",
        "shard_episodes=5",
        "seed=7",
        f"out={out}",
        "progress=true",
        f"hydra.run.dir={out}_hydra",
    ]


@pytest.fixture(scope="module")
def reach_reference(tmp_path_factory):
    """The uninterrupted dataset, in-process, with another worker count and batch size."""
    from rl.data.collection import collect

    return EpisodeDataset.open(collect(_reach_cfg(tmp_path_factory.mktemp("reach") / "reference", workers=1, envs_per_worker=3)))


@pytest.mark.slow  # left out of the default run; .ci/run runs it (-m slow)
@pytest.mark.parametrize("sig, group", SIGNALS, ids=SIGNAL_IDS)
def test_an_interrupted_collection_keeps_every_finished_episode_says_one_line_and_resumes_exactly(
    reach_reference, tmp_path, sig, group
):
    """Signalled once its bar has counted 6 episodes (the event), the command exits with 130 and
    one line: every episode the bar counted is in the dataset, those in no full shard yet too,
    and the same command run again completes the uninterrupted dataset."""
    out = tmp_path / "d"
    proc = start(_reach_cmd(out), tmp_path / "stdout")
    at_signal, stderr = signal_on_stderr(proc, lambda text: bar_count(text, REACH_EPISODES) >= 6, sig, group)
    assert proc.returncode == 130, stderr[-3000:]
    lines = said(stderr, "collect reach")
    assert len(lines) == 1 and "Traceback" not in stderr, lines
    kept = EpisodeDataset.open(out)
    assert lines[0] == (
        f"rerank-collect: interrupted: {kept.num_episodes} of {REACH_EPISODES} episodes kept in {out} "
        f"({len(kept.shards)} shards); rerun the same command to resume"
    )
    assert bar_count(at_signal, REACH_EPISODES) <= kept.num_episodes < REACH_EPISODES
    assert kept.manifest["episodes"] == kept.num_episodes, "the manifest counts the shards on disk"
    assert not [p for p in (out / "shards").iterdir() if p.name.startswith(".")], "no half-written shard left"
    steps = kept.steps()
    for ep in kept.episode_ids():  # every kept episode is whole
        rows = steps[steps[keys.EPISODE] == ep]
        assert bool(rows["next", "done"][-1]) and rows[keys.STEP].tolist() == list(range(rows.shape[0]))
    again = subprocess.run(_reach_cmd(out), capture_output=True, text=True, timeout=HANG_GUARD_S)
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    resumed = EpisodeDataset.open(out)
    assert resumed.episode_ids() == list(range(REACH_EPISODES)) and resumed.manifest["episodes"] == REACH_EPISODES
    _assert_same_tables(resumed, reach_reference)
