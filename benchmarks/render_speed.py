"""Offscreen rendering cost on lift_cube: ms per frame at 128x128 and 256x256, for the task camera and
the overview camera, without and with the traces of 16 candidate chunks (and, for reference,
with shadows on). Prints JSON.

    python benchmarks/render_speed.py            # MUJOCO_GL as set (egl without a display)
    python benchmarks/render_speed.py --frames 100

Frames are rendered from states of a real scripted lift episode (replayed), so the arm and cube
are where they are in the videos; each figure is the median of ``--repeats`` timed runs of
``--frames`` frames after a warm-up.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import rl  # noqa: F401  (MUJOCO_GL=egl without a display, before mujoco is imported)
import numpy as np
import torch

from rl import keys
from rl.data.rollout import RolloutRunner, episode_spec
from rl.envs.env import make_env
from rl.envs.lift_cube import LiftCubeSim
from rl.envs.render import EpisodeReplay, SceneRenderer, chunk_traces, gl_backend
from rl.policies.scripted import make_scripted


def _states(n: int) -> tuple[LiftCubeSim, list[np.ndarray], list]:
    """A lift episode's states (every few steps) and 16 candidate chunks with scores at its first decision."""
    spec = episode_spec("lift_cube", "seen", 0, 0)
    got = []
    policy = make_scripted("lift_cube", noise=1.0)
    RolloutRunner(make_env("lift_cube", 1), policy, replan_every=8, noise_seed=0).run([spec], got.append)
    rec = got[0]
    sim = LiftCubeSim()
    replay = EpisodeReplay(sim, rec.steps[keys.ACTION], rec.variant, spec.seed)
    replay.reset()
    states = []
    for t in range(rec.steps.shape[0]):
        states.append(sim.get_state())
        sim.step(replay.actions[t])
    pick = np.linspace(0, len(states) - 1, min(n, len(states))).round().astype(int)
    obs = make_env("lift_cube", 1).reset()
    cands = policy.sample(obs, 16)[0].numpy()
    traces = chunk_traces(sim.model, cands, np.linspace(0, 1, 16), chosen=15, start=obs[keys.POSE][0].numpy())
    return sim, [states[i] for i in pick], traces


def time_frames(renderer: SceneRenderer, sim, states, camera: str, traces, repeats: int) -> float:
    for s in states[:3]:  # warm-up
        sim.set_state(s)
        renderer.render(sim.data, camera, traces)
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for s in states:
            sim.set_state(s)
            renderer.render(sim.data, camera, traces)
        runs.append((time.perf_counter() - t0) / len(states) * 1e3)
    set_cost = []
    for s in states:  # set_state alone, subtracted: what a frame costs to render
        t0 = time.perf_counter()
        sim.set_state(s)
        set_cost.append(time.perf_counter() - t0)
    return round(statistics.median(runs) - float(np.mean(set_cost)) * 1e3, 2)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(1)
    sim, states, traces = _states(args.frames)
    out = {
        "task": "lift_cube",
        "gl_backend": gl_backend(),
        "frames_per_run": len(states),
        "repeats": args.repeats,
        "candidate_traces": len(traces),
        "trace_segments": int(sum(len(t.points) - 1 for t in traces)),
        "machine": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "load_average_at_start": [round(x, 2) for x in os.getloadavg()],
        "ms_per_frame": {},
    }
    for size in (128, 256):
        row = {}
        for shadows in (False, True):
            with SceneRenderer(sim.model, size, size, shadows=shadows) as r:
                for cam in ("top", "overview"):
                    for name, tr in (("", ()), ("+traces", traces)):
                        if shadows and tr:
                            continue
                        row[cam + name + ("+shadows" if shadows else "")] = time_frames(r, sim, states, cam, tr, args.repeats)
        out["ms_per_frame"][f"{size}x{size}"] = row
    out["load_average_at_end"] = [round(x, 2) for x in os.getloadavg()]
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
