"""Collector throughput against raw MuJoCo physics. Prints JSON.

    python benchmarks/collect_throughput.py [--envs-per-worker N] [--episodes E] [--tasks reach lift_cube fold_towel]

- raw: ``mj_step`` alone on each task model (arms holding a pose; the cube resting), steps/s.
- replay: ``mj_step`` alone on the scenes the collector simulates: the first 128 episodes of the
  same collection recorded once, then each recorded decision's simulator state restored and its
  executed steps' recorded joint commands applied (the grasps, contacts and moving arms of real
  episodes), timing only ``mj_step`` on one hot simulator. ``replay_max_joint_error`` checks it is
  the same physics (it reproduces the recorded joints). This is the like-for-like denominator:
  the resting scene is cheaper to simulate than a grasp.
- collector: ``rerank-collect``'s own code path (scripted policy, DIK, torchrl env, recording,
  shards on disk) with the settings of ``configs/collect.yaml`` (``envs_per_worker``,
  ``align_decisions``, ``shard_episodes``, ...), physics steps/s = env steps × substeps / wall
  time, with 1 and 2 workers. ``--episodes`` is per worker (default: 8 × envs_per_worker, so that
  the tail of the last episodes does not dominate); 2 workers run twice as many in all.
- ``one_worker.physics_only_steps_per_s``: the collector's own ``mj_step`` calls timed inside the
  1-worker run (grasps and a moving arm cost more than the resting scene of ``raw``): the
  ceiling of the collector on this machine.
Goal (issue #3): 1 worker >= 70% of raw on lift_cube; 2 workers >= 1.7x one worker. Timings are
wall-clock, and this machine's speed drifts by 20-30% within a minute or two (CPU time drifts
with it, so it is the processor's speed, not time taken by the hypervisor). So the resting and
replayed references are measured just before and just after each of the two 1-worker runs, and
each run is divided by the mean of the two references around it. On a shared machine, say what
else was running.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
import yaml  # noqa: E402

from rl.collect import collect  # noqa: E402
from rl.data import EpisodeDataset  # noqa: E402
from rl.envs.registry import TASKS, task_class  # noqa: E402
from rl.robot.model import HOME_JOINTS  # noqa: E402

CONFIG = Path(__file__).resolve().parent.parent / "configs" / "collect.yaml"


def raw_steps_per_s(task: str, seconds: float = 3.0) -> float:
    """Bare ``mj_step`` on the resting scene, timed over ``seconds``."""
    sim = task_class(task)()
    sim.reset(sim.variants("seen")[0], seed=0)
    sim.data.ctrl[sim.index.ctrl] = HOME_JOINTS
    mujoco.mj_step(sim.model, sim.data, nstep=100)
    n, t = 0, time.perf_counter()
    while time.perf_counter() - t < seconds:
        mujoco.mj_step(sim.model, sim.data, nstep=200)
        n += 200
    return n / (time.perf_counter() - t)


def raw_replay_steps_per_s(task: str, dataset: str, max_decisions: int = 1500) -> dict:
    """Bare ``mj_step`` throughput on a dataset's own scenes (see the module docstring)."""
    ds = EpisodeDataset.open(dataset)
    dec, steps = ds.decisions(), ds.steps()
    k = int(ds.manifest["replan_every"])
    ep, step = steps["episode"].numpy(), steps["step"].numpy()
    order = np.lexsort((step, ep))
    ep_sorted = ep[order]
    first = {int(e): int(i) for e, i in zip(*np.unique(ep_sorted, return_index=True))}
    length = dict(zip(*np.unique(ep_sorted, return_counts=True)))
    action = steps["action"].numpy().astype(np.float64)[order]
    joints_next = steps["next", "observation", "joints"].numpy()[order]
    sim = task_class(task)()
    lo, hi = sim.index.lower, sim.index.upper
    pick = np.random.default_rng(0).permutation(dec.shape[0])[:max_decisions]
    seconds, n, worst = 0.0, 0, 0.0
    for i in pick.tolist():
        e, t = int(dec["episode"][i]), int(dec["t"][i])
        sim.set_state(dec["sim_state"][i].numpy())
        rows = range(first[e] + t, first[e] + min(t + k, int(length[e])))
        for r in rows:
            sim.data.ctrl[sim.index.ctrl] = np.clip(action[r], lo, hi)
            tic = time.perf_counter()
            mujoco.mj_step(sim.model, sim.data, nstep=sim.substeps)
            seconds += time.perf_counter() - tic
            n += sim.substeps
        mujoco.mj_kinematics(sim.model, sim.data)
        worst = max(worst, float(np.abs(sim.joints() - joints_next[rows[-1]]).max()))
    return {"steps_per_s": n / seconds, "physics_steps": n, "decisions": len(pick), "replay_max_joint_error": worst}


@contextlib.contextmanager
def timed_mj_step():
    """Sum the wall time of every ``mujoco.mj_step`` call made in this process."""
    acc = {"seconds": 0.0, "steps": 0}
    orig = mujoco.mj_step

    def step(m, d, nstep=1):
        t = time.perf_counter()
        orig(m, d, nstep=nstep)
        acc["seconds"] += time.perf_counter() - t
        acc["steps"] += nstep

    mujoco.mj_step = step
    try:
        yield acc
    finally:
        mujoco.mj_step = orig


def collection_config(task: str, workers: int, episodes: int, defaults: dict, envs_per_worker: int, out: str) -> dict:
    return {"task": {"name": task, "shaped_reward": False},
               "policy": {"name": "scripted", "_target_": "rl.policies.scripted.make_scripted", "task_name": task,
                          "noise": 1.0, "chunk_len": 16},
               "episodes": episodes, "workers": workers, "envs_per_worker": envs_per_worker, "variant_set": "seen",
               "out": out, "seed": 0, "gamma": defaults["gamma"], "replan_every": defaults["replan_every"],
               "shard_episodes": defaults["shard_episodes"], "align_decisions": defaults["align_decisions"],
               "torch_threads": defaults["torch_threads"], "worker_start": defaults.get("worker_start", "auto"), "progress": False}


def collector_steps_per_s(task: str, workers: int, episodes: int, defaults: dict, envs_per_worker: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        cfg = collection_config(task, workers, episodes, defaults, envs_per_worker, f"{tmp}/d")
        with timed_mj_step() as phys:
            t = time.perf_counter()
            with contextlib.redirect_stdout(sys.stderr):  # stdout carries only the JSON
                collect(cfg)
            wall = time.perf_counter() - t
        manifest = json.load(open(f"{tmp}/d/manifest.json"))
    substeps = task_class(task)().substeps
    out = {"workers": workers, "episodes": episodes, "envs_per_worker": envs_per_worker, "env_steps": manifest["env_steps"],
           "seconds": wall, "control_steps_per_s": manifest["env_steps"] / wall,
           "physics_steps_per_s": manifest["env_steps"] * substeps / wall}
    if workers == 1:  # the only worker runs in this process, so its mj_step calls were timed
        out["physics_only_steps_per_s"] = phys["steps"] / phys["seconds"]
        out["physics_share_of_wall"] = phys["seconds"] / wall
    return out


def main() -> None:
    defaults = yaml.safe_load(CONFIG.read_text())
    ap = argparse.ArgumentParser()
    ap.add_argument("--envs-per-worker", type=int, default=int(defaults["envs_per_worker"]))
    ap.add_argument("--episodes", type=int, default=None, help="episodes per worker (default 8 x envs_per_worker)")
    ap.add_argument("--tasks", nargs="*", default=sorted(TASKS))
    ap.add_argument("--collector-task", default="lift_cube")
    args = ap.parse_args()
    episodes = args.episodes if args.episodes is not None else 8 * args.envs_per_worker
    torch.set_num_threads(1)
    task = args.collector_task
    raw = {t: raw_steps_per_s(t) for t in args.tasks}
    with tempfile.TemporaryDirectory() as tmp:
        # scenes to replay: the first episodes of the same collection (seed 0)
        with contextlib.redirect_stdout(sys.stderr):
            collect(collection_config(task, 1, min(episodes, 128), defaults, args.envs_per_worker, f"{tmp}/scenes"))

        def references() -> dict:
            return {"resting": raw_steps_per_s(task), "replay": raw_replay_steps_per_s(task, f"{tmp}/scenes")}

        # each 1-worker run between two reference measurements, the 2-worker run between the
        # two 1-worker runs: every comparison is between figures taken a few seconds apart
        ref = [references()]
        one = collector_steps_per_s(task, 1, episodes, defaults, args.envs_per_worker)
        ref.append(references())
        two = collector_steps_per_s(task, 2, 2 * episodes, defaults, args.envs_per_worker)
        ref.append(references())
        one_again = collector_steps_per_s(task, 1, episodes, defaults, args.envs_per_worker)
        ref.append(references())
    around = [(ref[0], ref[1]), (ref[2], ref[3])]

    def fraction(run: dict, pair: tuple, kind: str) -> float:
        level = [r["replay"]["steps_per_s"] if kind == "replay" else r["resting"] for r in pair]
        return run["physics_steps_per_s"] / (0.5 * (level[0] + level[1]))

    runs = [one, one_again]
    frac_replay = [fraction(r, p, "replay") for r, p in zip(runs, around)]
    frac_resting = [fraction(r, p, "resting") for r, p in zip(runs, around)]
    one_mean = 0.5 * (one["physics_steps_per_s"] + one_again["physics_steps_per_s"])
    out = {
        "raw_physics_steps_per_s": raw,
        "references": ref,  # resting-scene and replayed-scene raw physics just before and just after each 1-worker run
        "collector": {"task": task, "align_decisions": defaults["align_decisions"], "worker_start": defaults.get("worker_start", "auto"),
                      "shard_episodes": defaults["shard_episodes"], "one_worker": one, "two_workers": two, "one_worker_again": one_again},
        # each 1-worker run against the mean of the references taken just before and just after it
        "one_worker_fraction_of_raw_replay": float(np.mean(frac_replay)),
        "one_worker_fraction_of_raw_resting": float(np.mean(frac_resting)),
        "per_run_fraction_of_raw_replay": frac_replay,
        "per_run_fraction_of_raw_resting": frac_resting,
        "two_over_one": two["physics_steps_per_s"] / one_mean,
        "goals": {"one_worker_fraction_of_raw": 0.7, "two_over_one": 1.7},
        "cpu_count": os.cpu_count(),
        "load_average_1min_at_end": os.getloadavg()[0],
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
