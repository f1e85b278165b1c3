"""Collector throughput against raw MuJoCo physics. Prints JSON.

    python benchmarks/collect_throughput.py [--envs-per-worker N] [--episodes E] [--tasks reach lift_cube fold_towel]
                                            [--every 4.0] [--burst 0.4]

- raw: ``mj_step`` alone on each task model (arms holding a pose; the cube resting), steps/s.
- references, for the 1-worker runs: bare ``mj_step`` on one hot simulator, in bursts of
  ``--burst`` s every ``--every`` s of the collector's run (the collector paused meanwhile; its
  wall time leaves the bursts out), so that the collector and its raw references are measured
  over the same minutes. This machine's speed drifts by 20-30% within a minute or two (CPU time
  drifts with it: it is the processor's speed, not the hypervisor's steal), which made
  references taken before and after a run disagree with each other by up to 30%.
  - ``replay``: the scenes the collector simulates. The first 128 episodes of the same
    collection are recorded once; a burst restores recorded decisions' simulator states and
    applies their executed steps' recorded joint commands (the grasps, contacts and moving arms
    of real episodes). ``replay_max_joint_error`` checks it is the same physics (it reproduces
    the recorded joints). The like-for-like denominator: a grasp costs more than a resting scene.
  - ``resting``: the resting scene of ``raw``.
- collector: ``rerank-collect``'s own code path (scripted policy, DIK, torchrl env, recording,
  shards on disk) with the settings of ``configs/collect.yaml`` (``envs_per_worker``,
  ``align_decisions``, ``shard_episodes``, ``worker_start``, ...), physics steps/s = env steps ×
  substeps / wall time, with 1 worker (twice, before and after the 2-worker run) and 2 workers.
  ``--episodes`` is per worker (default: 8 × envs_per_worker, so that the tail of the last
  episodes does not dominate); 2 workers run twice as many in all.
- ``one_worker.physics_only_steps_per_s``: the collector's own ``mj_step`` calls timed inside the
  1-worker run: the ceiling of the collector on this machine. ``physics_only_over_raw_replay``: that
  ceiling against the hot replay (below 1 where 128 simulations' data fall out of the caches);
  ``fraction_of_raw_replay`` = ``physics_share_of_wall`` × ``physics_only_over_raw_replay``.
Goals: 1 worker >= 85% of raw replayed physics on lift_cube (issue #16; 70% before, issue #3);
2 workers >= 1.7x one worker. Timings are wall-clock; on a shared machine, say what else was running.

``--task metaworld:assembly-v3`` (any Meta-World task; issue #25) measures a Meta-World collection
instead: raw ``mj_step`` of the same model (the scene after a reset) against ``rerank-collect`` with
the noisy scripted expert (chunks of 8, noise 0.4), 1 worker, physics steps/s = env steps x
``frame_skip`` / wall. The expert writes its chunks by running itself on a private simulator
(:mod:`rl.policies.lookahead`), so ``all_physics`` adds its private steps: a base that simulates
as much as it acts halves the rate at which episodes are recorded.

``--backend ray`` (issue #16) measures the Ray backend instead: one local worker, then one and two
Ray workers on a Ray of 2 CPUs started here (see :func:`ray_scaling`); goal: two Ray workers >= 1.7x
one local worker, and Ray's overhead per episode against the local backend.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import tempfile
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from rl.cli import compose  # noqa: E402
from rl.data.collection import collect  # noqa: E402
from rl.data.config import CollectConfig  # noqa: E402
from rl.data import EpisodeDataset  # noqa: E402
from rl.envs.registry import TASKS, task_class  # noqa: E402
from rl.robot.model import HOME_JOINTS  # noqa: E402


def resting_sim(task: str):
    """A task simulator in its resting scene: first seen variant, arms holding the home pose,
    100 steps settled."""
    sim = task_class(task)()
    sim.reset(sim.variants("seen")[0], seed=0)
    sim.data.ctrl[sim.index.ctrl] = HOME_JOINTS
    mujoco.mj_step(sim.model, sim.data, nstep=100)
    return sim


def raw_steps_per_s(task: str, seconds: float = 3.0) -> float:
    """Bare ``mj_step`` on the resting scene, timed over ``seconds``."""
    sim = resting_sim(task)
    n, t = 0, time.perf_counter()
    while time.perf_counter() - t < seconds:
        mujoco.mj_step(sim.model, sim.data, nstep=200)
        n += 200
    return n / (time.perf_counter() - t)


class References:
    """Bare ``mj_step`` on replayed recorded scenes and on the resting scene, in short bursts
    (see the module docstring). ``mj_step`` is the unwrapped function, so bursts are not counted
    as the collector's physics."""

    def __init__(self, task: str, dataset: str, mj_step, max_decisions: int = 1500):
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
        self.sim = task_class(task)()
        lo, hi = self.sim.index.lower, self.sim.index.upper
        self.scenes = []  # (simulator state, joint commands of the executed steps, recorded joints after them)
        for i in np.random.default_rng(0).permutation(dec.shape[0])[:max_decisions].tolist():
            e, t = int(dec["episode"][i]), int(dec["t"][i])
            rows = np.arange(first[e] + t, first[e] + min(t + k, int(length[e])))
            self.scenes.append((dec["sim_state"][i].numpy(), np.clip(action[rows], lo, hi), joints_next[rows[-1]]))
        self.resting = resting_sim(task)  # built before the collector wraps mj_step
        self.mj_step = mj_step
        self.cursor = 0
        self.worst_joint_error = 0.0
        self.reset_totals()

    def reset_totals(self) -> None:
        self.totals = {"replay": [0, 0.0], "resting": [0, 0.0]}
        self.bursts = 0

    def burst(self, seconds: float) -> None:
        sim, step, tot = self.sim, self.mj_step, self.totals
        end = time.perf_counter() + seconds
        while time.perf_counter() < end:
            state, commands, joints_after = self.scenes[self.cursor]
            self.cursor = (self.cursor + 1) % len(self.scenes)
            sim.set_state(state)
            for cmd in commands:
                sim.data.ctrl[sim.index.ctrl] = cmd
                tic = time.perf_counter()
                step(sim.model, sim.data, nstep=sim.substeps)
                tot["replay"][1] += time.perf_counter() - tic
                tot["replay"][0] += sim.substeps
            mujoco.mj_kinematics(sim.model, sim.data)
            self.worst_joint_error = max(self.worst_joint_error, float(np.abs(sim.joints() - joints_after).max()))
        rest = self.resting
        tic = time.perf_counter()
        while time.perf_counter() - tic < seconds:
            step(rest.model, rest.data, nstep=200)
            tot["resting"][0] += 200
        tot["resting"][1] += time.perf_counter() - tic
        self.bursts += 1

    def rates(self) -> dict:
        return {
            "replay_steps_per_s": self.totals["replay"][0] / self.totals["replay"][1],
            "resting_steps_per_s": self.totals["resting"][0] / self.totals["resting"][1],
            "bursts": self.bursts,
            "replay_max_joint_error": self.worst_joint_error,
        }


@contextlib.contextmanager
def timed_mj_step(refs: References | None = None, every: float = 4.0, burst: float = 0.4):
    """Sum the wall time of every ``mujoco.mj_step`` call made in this process; with ``refs``,
    run a reference burst every ``every`` s (its wall time summed in ``excluded``)."""
    acc = {"seconds": 0.0, "steps": 0, "excluded": 0.0}
    orig = mujoco.mj_step
    due = [time.perf_counter() + every]

    def step(m, d, nstep=1):
        t = time.perf_counter()
        orig(m, d, nstep=nstep)
        now = time.perf_counter()
        acc["seconds"] += now - t
        acc["steps"] += nstep
        if refs is not None and now > due[0]:
            refs.burst(burst)
            done = time.perf_counter()
            acc["excluded"] += done - now
            due[0] = done + every

    mujoco.mj_step = step
    try:
        yield acc
    finally:
        mujoco.mj_step = orig


def collection_config(
    task: str, workers: int, episodes: int, envs_per_worker: int, out: str, backend: str = "local"
) -> CollectConfig:
    """``rerank-collect task=TASK`` (the scripted base) as composed from configs/collect.yaml, at these sizes."""
    return compose(
        "collect",
        [
            f"task={task}",
            f"workers={workers}",
            f"episodes={episodes}",
            f"envs_per_worker={envs_per_worker}",
            f"out={out}",
            "progress=false",
            f"backend={backend}",
        ],
    )


def collector_steps_per_s(
    task: str,
    workers: int,
    episodes: int,
    envs_per_worker: int,
    refs: References | None = None,
    every: float = 4.0,
    burst: float = 0.4,
    backend: str = "local",
) -> dict:
    if refs is not None:
        refs.reset_totals()
    with tempfile.TemporaryDirectory() as tmp:
        cfg = collection_config(task, workers, episodes, envs_per_worker, f"{tmp}/d", backend)
        with timed_mj_step(refs, every, burst) as phys:
            t = time.perf_counter()
            with contextlib.redirect_stdout(sys.stderr):  # stdout carries only the JSON
                collect(cfg)
            wall = time.perf_counter() - t - phys["excluded"]
        manifest = json.load(open(f"{tmp}/d/manifest.json"))
    substeps = task_class(task)().substeps
    out = {
        "workers": workers,
        "episodes": episodes,
        "envs_per_worker": envs_per_worker,
        "env_steps": manifest["env_steps"],
        "seconds": wall,
        "control_steps_per_s": manifest["env_steps"] / wall,
        "physics_steps_per_s": manifest["env_steps"] * substeps / wall,
    }
    if workers == 1 and phys["steps"]:  # the only worker ran in this process (not on Ray), so its mj_step calls were timed
        out["physics_only_steps_per_s"] = phys["steps"] / phys["seconds"]
        out["physics_share_of_wall"] = phys["seconds"] / wall
    if refs is not None:
        out["references"] = refs.rates()
        out["fraction_of_raw_replay"] = out["physics_steps_per_s"] / out["references"]["replay_steps_per_s"]
        out["fraction_of_raw_resting"] = out["physics_steps_per_s"] / out["references"]["resting_steps_per_s"]
        if "physics_only_steps_per_s" in out:  # the collector's own mj_step against the hot replay: < 1 by cache effects
            out["physics_only_over_raw_replay"] = out["physics_only_steps_per_s"] / out["references"]["replay_steps_per_s"]
    return out


def ray_scaling(task: str, episodes: int, envs_per_worker: int) -> dict:
    """``--backend ray``: one local worker, then one and two Ray workers (a Ray of 2 CPUs started
    here, its worker processes warmed by a small collection first, so the figures are the steady
    state a long collection sees; the cold start is reported apart), each on ``episodes`` per worker.
    Ray's per-episode overhead: (one Ray worker's wall - one local worker's wall) / episodes."""
    import ray

    one_local = collector_steps_per_s(task, 1, episodes, envs_per_worker)
    t = time.perf_counter()
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    ray_start = time.perf_counter() - t
    try:
        t = time.perf_counter()
        collector_steps_per_s(task, 2, 4, envs_per_worker, backend="ray")  # starts and warms 2 worker processes
        cold_seconds = time.perf_counter() - t
        one_ray = collector_steps_per_s(task, 1, episodes, envs_per_worker, backend="ray")
        two_ray = collector_steps_per_s(task, 2, 2 * episodes, envs_per_worker, backend="ray")
    finally:
        ray.shutdown()
    return {
        "task": task,
        "episodes_per_worker": episodes,
        "envs_per_worker": envs_per_worker,
        "one_local_worker": one_local,
        "one_ray_worker": one_ray,
        "two_ray_workers": two_ray,
        "two_ray_over_one_local": two_ray["physics_steps_per_s"] / one_local["physics_steps_per_s"],
        "one_ray_over_one_local": one_ray["physics_steps_per_s"] / one_local["physics_steps_per_s"],
        "ray_overhead_ms_per_episode": 1e3 * (one_ray["seconds"] - one_local["seconds"]) / episodes,
        "local_ms_per_episode": 1e3 * one_local["seconds"] / episodes,
        "ray_init_seconds": ray_start,
        "ray_warmup_collection_seconds": cold_seconds,  # 4 episodes on 2 fresh Ray workers: their start-up
        "goals": {"two_ray_over_one_local": 1.7},
        "cpu_count": os.cpu_count(),
        "load_average_1min_at_end": os.getloadavg()[0],
    }


def metaworld_throughput(task: str, episodes: int, envs_per_worker: int) -> dict:
    """The Meta-World comparison of the module doc: raw ``mj_step`` against the collector."""
    from rl.envs import metaworld as mw
    from rl.envs.gym_names import split_task_name

    task_id = split_task_name(task)
    env = mw.make_env(task_id)
    env.reset()
    n, t = 0, time.perf_counter()
    while time.perf_counter() - t < 3.0:
        mujoco.mj_step(env.model, env.data, nstep=200)
        n += 200
    raw = n / (time.perf_counter() - t)
    # Meta-World's own loop: its env.step (5 substeps, sites, observation, reward) and its expert, nothing recorded
    expert = mw.expert(task_id)
    obs, _ = env.reset()
    n, t = 0, time.perf_counter()
    while time.perf_counter() - t < 3.0:
        obs, _, _, truncated, _ = env.step(expert.get_action(obs))
        n += 1
        if truncated or env.curr_path_length >= 200:
            obs, _ = env.reset()
    loop = n * int(env.frame_skip) / (time.perf_counter() - t)
    chunk_len = 8
    with tempfile.TemporaryDirectory() as tmp:
        cfg = compose(
            "collect",
            [
                "task=metaworld",
                f"task.id={task_id}",
                "task.max_episode_steps=200",
                "policy=scripted",
                "policy.noise=0.4",
                f"policy.chunk_len={chunk_len}",
                f"replan_every={chunk_len}",
                f"episodes={episodes}",
                "workers=1",
                f"envs_per_worker={envs_per_worker}",
                f"out={tmp}/data",
                "progress=false",
            ],
        )
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(sys.stderr):
            collect(cfg)
        wall = time.perf_counter() - t0
        ds = EpisodeDataset.open(f"{tmp}/data")
        env_steps = int(ds.manifest["env_steps"])
        # each chunk's private run steps T - 1 times (its last action is not simulated ahead;
        # episodes of 200 steps never reach Meta-World's 500, where the private run stops early)
        private = int(ds.decisions().shape[0]) * (chunk_len - 1)
    skip = int(env.frame_skip)
    collector = env_steps * skip / wall
    return {
        "task": task,
        "raw_physics_steps_per_s": raw,
        "metaworld_loop_physics_steps_per_s": loop,
        "metaworld_loop_fraction_of_raw": loop / raw,
        "frame_skip": skip,
        "episodes": episodes,
        "env_steps": env_steps,
        "wall_s": wall,
        "collector_env_physics_steps_per_s": collector,
        "private_expert_steps": private,
        "collector_all_physics_steps_per_s": (env_steps + private) * skip / wall,
        "env_physics_fraction_of_raw": collector / raw,
        "all_physics_fraction_of_raw": (env_steps + private) * skip / wall / raw,
        "all_physics_fraction_of_metaworld_loop": (env_steps + private) * skip / wall / loop,
        "cpu_count": os.cpu_count(),
        "load_average_1min_at_end": os.getloadavg()[0],
    }


def main() -> None:
    defaults = compose("collect")  # what rerank-collect runs with
    ap = argparse.ArgumentParser()
    ap.add_argument("--envs-per-worker", type=int, default=int(defaults.envs_per_worker))
    ap.add_argument("--episodes", type=int, default=None, help="episodes per worker (default 8 x envs_per_worker)")
    ap.add_argument("--tasks", nargs="*", default=sorted(TASKS))
    ap.add_argument("--collector-task", default="lift_cube")
    ap.add_argument("--every", type=float, default=4.0, help="seconds of collection between reference bursts")
    ap.add_argument("--burst", type=float, default=0.4, help="seconds of each reference (replayed, then resting) per burst")
    ap.add_argument("--task", default=None, help="metaworld:<task>: the Meta-World comparison (module doc)")
    ap.add_argument(
        "--backend",
        choices=["local", "ray"],
        default="local",
        help="local: the raw-physics comparison; ray: one local worker against one and two Ray workers",
    )
    args = ap.parse_args()
    episodes = args.episodes if args.episodes is not None else 8 * args.envs_per_worker
    torch.set_num_threads(1)
    task = args.collector_task
    if args.task is not None:
        if not args.task.startswith("metaworld:"):
            raise SystemExit(f"--task takes a Meta-World task (metaworld:assembly-v3), got {args.task!r}")
        print(json.dumps(metaworld_throughput(args.task, args.episodes or 32, min(args.envs_per_worker, 16)), indent=2))
        return
    if args.backend == "ray":
        print(json.dumps(ray_scaling(task, episodes, args.envs_per_worker), indent=2))
        return
    raw = {t: raw_steps_per_s(t) for t in args.tasks}
    with tempfile.TemporaryDirectory() as tmp:
        # scenes to replay: the first episodes of the same collection (seed 0)
        with contextlib.redirect_stdout(sys.stderr):
            collect(collection_config(task, 1, min(episodes, 128), args.envs_per_worker, f"{tmp}/scenes"))
        refs = References(task, f"{tmp}/scenes", mujoco.mj_step)
    one = collector_steps_per_s(task, 1, episodes, args.envs_per_worker, refs, args.every, args.burst)
    two = collector_steps_per_s(task, 2, 2 * episodes, args.envs_per_worker)
    one_again = collector_steps_per_s(task, 1, episodes, args.envs_per_worker, refs, args.every, args.burst)
    runs = [one, one_again]
    one_mean = 0.5 * (one["physics_steps_per_s"] + one_again["physics_steps_per_s"])
    out = {
        "raw_physics_steps_per_s": raw,
        "collector": {
            "task": task,
            "align_decisions": defaults.align_decisions,
            "worker_start": str(defaults.worker_start),
            "shard_episodes": defaults.shard_episodes,
            "one_worker": one,
            "two_workers": two,
            "one_worker_again": one_again,
        },
        # each 1-worker run against the references interleaved with it
        "one_worker_fraction_of_raw_replay": float(np.mean([r["fraction_of_raw_replay"] for r in runs])),
        "one_worker_fraction_of_raw_resting": float(np.mean([r["fraction_of_raw_resting"] for r in runs])),
        # fraction_of_raw_replay = physics_share_of_wall x physics_only_over_raw_replay
        "one_worker_physics_only_over_raw_replay": float(np.mean([r["physics_only_over_raw_replay"] for r in runs])),
        "two_over_one": two["physics_steps_per_s"] / one_mean,
        "goals": {"one_worker_fraction_of_raw": 0.85, "two_over_one": 1.7},
        "cpu_count": os.cpu_count(),
        "load_average_1min_at_end": os.getloadavg()[0],
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
