"""Collector throughput against raw MuJoCo physics. Prints JSON.

    python benchmarks/collect_throughput.py [--episodes 48] [--tasks reach lift_cube fold_towel]

- raw: ``mj_step`` alone on each task model (arms holding a pose; the cube resting), steps/s.
- collector: ``rerank-collect``'s own code path (scripted policy, DIK, torchrl env, recording,
  shards on disk), physics steps/s = env steps × substeps / wall time, with 1 and 2 workers.
Goal (issue): 1 worker >= 70% of raw on lift_cube; 2 workers >= 1.7x one worker.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import os
import tempfile
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from rl.collect import collect  # noqa: E402
from rl.envs.registry import TASKS, task_class  # noqa: E402
from rl.robot.model import HOME_JOINTS  # noqa: E402


def raw_steps_per_s(task: str, steps: int = 20000) -> float:
    sim = task_class(task)()
    sim.reset(sim.variants("seen")[0], seed=0)
    sim.data.ctrl[sim.index.ctrl] = HOME_JOINTS
    mujoco.mj_step(sim.model, sim.data, nstep=100)
    t = time.perf_counter()
    mujoco.mj_step(sim.model, sim.data, nstep=steps)
    return steps / (time.perf_counter() - t)


def collector_steps_per_s(task: str, workers: int, episodes: int, envs_per_worker: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        cfg = {"task": {"name": task, "shaped_reward": False},
               "policy": {"name": "scripted", "_target_": "rl.policies.scripted.make_scripted", "task_name": task,
                          "noise": 1.0, "chunk_len": 16},
               "episodes": episodes, "workers": workers, "envs_per_worker": envs_per_worker, "variant_set": "seen",
               "out": f"{tmp}/d", "seed": 0, "gamma": 0.99, "replan_every": 8, "shard_episodes": 8, "progress": False}
        t = time.perf_counter()
        with contextlib.redirect_stdout(sys.stderr):  # stdout carries only the JSON
            collect(cfg)
        wall = time.perf_counter() - t
        manifest = json.load(open(f"{tmp}/d/manifest.json"))
    substeps = task_class(task)().substeps
    return {"workers": workers, "episodes": episodes, "env_steps": manifest["env_steps"], "seconds": wall,
            "control_steps_per_s": manifest["env_steps"] / wall, "physics_steps_per_s": manifest["env_steps"] * substeps / wall}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=48)
    ap.add_argument("--envs-per-worker", type=int, default=16)
    ap.add_argument("--tasks", nargs="*", default=sorted(TASKS))
    ap.add_argument("--collector-task", default="lift_cube")
    args = ap.parse_args()
    torch.set_num_threads(1)
    raw = {t: raw_steps_per_s(t) for t in args.tasks}
    one = collector_steps_per_s(args.collector_task, 1, args.episodes, args.envs_per_worker)
    two = collector_steps_per_s(args.collector_task, 2, 2 * args.episodes, args.envs_per_worker)
    out = {
        "raw_physics_steps_per_s": raw,
        "collector": {"task": args.collector_task, "one_worker": one, "two_workers": two},
        "one_worker_fraction_of_raw": one["physics_steps_per_s"] / raw[args.collector_task] if args.collector_task in raw else None,
        "two_over_one": two["physics_steps_per_s"] / one["physics_steps_per_s"],
        "goals": {"one_worker_fraction_of_raw": 0.7, "two_over_one": 1.7},
        "cpu_count": os.cpu_count(),
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
