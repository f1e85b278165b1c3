"""Collection capacity per task and its projection to large Ray clusters. Prints JSON.

    python benchmarks/capacity.py [--tasks reach lift_cube fold_towel] [--episodes reach=1024 lift_cube=1024 fold_towel=128]
                                  [--link-gbit 10] [--shared-fs-gbyte 1]

Measured, per task, on this machine:

- ``episodes_per_core_hour``: one local worker (one process, one core) collecting the scripted
  base with the settings of ``configs/collect.yaml``; wall time includes the last batch's tail.
- ``bytes_per_episode``: the dataset's shards on disk over its episodes.
- ``driver_seconds_per_episode``: CPU time of the Ray driver process (every thread, Ray's own
  included) per episode of a one-worker Ray collection (``--ray-episodes``, a Ray of 2 CPUs
  started here, its worker warmed first) when the driver commits the shards (the default, no
  shared filesystem); ``driver_seconds_per_episode_shared_fs``: the same with
  ``ray.shared_filesystem: true``, where workers write their shards and send metadata only.
  Both include the driver's idle background (Ray's threads), which does not grow with the
  episodes, so for a slow task (fold_towel) they are upper bounds.

Projected, for ``C`` cores of workers (one worker per core, each as fast as this machine's; a
cluster's cores are rarely slower, often faster): demand ``C x episodes per core-second``, against
three ceilings: the driver (``1 / driver_seconds_per_episode`` episodes/s, one process), the
driver's network link (``--link-gbit``, 10 GbE by default: an assumption, not a measurement) for
shard bytes, and, with a shared filesystem, its write bandwidth (``--shared-fs-gbyte`` GB/s, an
assumption too). The first ceiling demand meets is the bottleneck at that size; ``none`` means the
workers themselves are (capacity grows linearly there).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch  # noqa: E402

from rl.cli import compose  # noqa: E402
from rl.data.collection import collect  # noqa: E402
from rl.data.config import CollectConfig  # noqa: E402
from rl.data.ray_pool import Backend, RayConfig  # noqa: E402

DEFAULT_EPISODES = {"reach": 1024, "lift_cube": 1024, "fold_towel": 128}
RAY_EPISODES = {"reach": 512, "lift_cube": 256, "fold_towel": 32}
CORES = (1, 64, 1024)


def collection_config(task: str, episodes: int, out: str, shard_episodes: int | None) -> CollectConfig:
    """``rerank-collect task=TASK workers=1`` (the scripted base) as composed from configs/collect.yaml."""
    return compose(
        "collect",
        [
            f"task={task}",
            f"episodes={episodes}",
            "workers=1",
            f"out={out}",
            "progress=false",
            *([f"shard_episodes={shard_episodes}"] if shard_episodes else []),
        ],
    )


def driver_cpu_per_episode(cfg: CollectConfig, episodes: int, shared_filesystem: bool) -> float:
    """CPU seconds the driver process (all its threads, Ray's included) spends per episode of a
    one-worker Ray collection: receiving, unpickling and committing shards, the manifest, progress."""
    with tempfile.TemporaryDirectory() as tmp:
        run = dataclasses.replace(
            cfg, episodes=episodes, out=f"{tmp}/d", backend=Backend.ray, ray=RayConfig(shared_filesystem=shared_filesystem)
        )
        t = time.process_time()
        with contextlib.redirect_stdout(sys.stderr):
            collect(run)
        return (time.process_time() - t) / episodes


def projection(
    per_core_per_s: float,
    bytes_per_episode: float,
    driver_s: float,
    driver_s_shared: float,
    link_bytes_per_s: float,
    shared_fs_bytes_per_s: float,
) -> dict:
    ceilings = {
        "driver_commits": {"driver": 1.0 / driver_s, "driver_link": link_bytes_per_s / bytes_per_episode},
        "shared_filesystem": {"driver": 1.0 / driver_s_shared, "filesystem": shared_fs_bytes_per_s / bytes_per_episode},
    }
    out = {}
    for mode, limits in ceilings.items():
        rows = []
        for cores in CORES:
            demand = cores * per_core_per_s
            cap = min(limits.values())
            bottleneck = min(limits, key=limits.get) if demand > cap else "none (the workers)"
            rate = min(demand, cap)
            rows.append(
                {
                    "cores": cores,
                    "episodes_per_s": rate,
                    "episodes_per_hour": 3600 * rate,
                    "bottleneck": bottleneck,
                    "cores_at_which_it_binds": cap / per_core_per_s,
                }
            )
        out[mode] = {"ceilings_episodes_per_s": limits, "by_cores": rows}
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--tasks", nargs="*", default=list(DEFAULT_EPISODES))
    ap.add_argument("--episodes", nargs="*", default=[], help="task=count overrides, e.g. fold_towel=64")
    ap.add_argument("--ray-episodes", nargs="*", default=[], help="task=count overrides of the Ray driver runs")
    ap.add_argument("--shard-episodes", type=int, default=None, help="episodes per shard (default: configs/collect.yaml's)")
    ap.add_argument("--link-gbit", type=float, default=10.0, help="assumed network link into the driver, Gbit/s")
    ap.add_argument("--shared-fs-gbyte", type=float, default=1.0, help="assumed shared filesystem write bandwidth, GB/s")
    args = ap.parse_args()
    counts = {**DEFAULT_EPISODES, **{k: int(v) for k, v in (a.split("=") for a in args.episodes)}}
    ray_counts = {**RAY_EPISODES, **{k: int(v) for k, v in (a.split("=") for a in args.ray_episodes)}}
    torch.set_num_threads(1)
    import ray

    tasks = {}
    for task in args.tasks:
        with tempfile.TemporaryDirectory() as tmp:
            cfg = collection_config(task, counts[task], f"{tmp}/d", args.shard_episodes)
            t = time.perf_counter()
            with contextlib.redirect_stdout(sys.stderr):
                collect(cfg)
            wall = time.perf_counter() - t
            manifest = json.loads(Path(f"{tmp}/d/manifest.json").read_text())
            disk = sum(f.stat().st_size for f in Path(f"{tmp}/d/shards").rglob("*") if f.is_file())
        ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
        try:
            driver_cpu_per_episode(cfg, 4, False)  # start the worker process (imports) outside the timing
            driver_s = driver_cpu_per_episode(cfg, ray_counts[task], False)
            driver_s_shared = driver_cpu_per_episode(cfg, ray_counts[task], True)
        finally:
            ray.shutdown()
        per_s = manifest["episodes"] / wall
        bytes_per_episode = disk / manifest["episodes"]
        tasks[task] = {
            "episodes": manifest["episodes"],
            "seconds": wall,
            "env_steps": manifest["env_steps"],
            "episodes_per_core_hour": 3600 * per_s,
            "env_steps_per_core_s": manifest["env_steps"] / wall,
            "bytes_per_episode": bytes_per_episode,
            "driver_seconds_per_episode": driver_s,
            "driver_seconds_per_episode_shared_fs": driver_s_shared,
            "projection": projection(
                per_s, bytes_per_episode, driver_s, driver_s_shared, args.link_gbit * 1e9 / 8, args.shared_fs_gbyte * 1e9
            ),
        }
        print(f"{task}: {3600 * per_s:,.0f} episodes per core-hour", file=sys.stderr)
    print(
        json.dumps(
            {
                "tasks": tasks,
                "assumptions": {
                    "link_gbit": args.link_gbit,
                    "shared_fs_gbyte_per_s": args.shared_fs_gbyte,
                    "one_worker_per_core": True,
                },
                "envs_per_worker": cfg.envs_per_worker,
                "shard_episodes": cfg.shard_episodes,
                "cpu_count": os.cpu_count(),
                "load_average_1min_at_end": os.getloadavg()[0],
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
