"""Latency of ``FlowChunkPolicy.sample`` for one observation, n = 1, 16, 64 samples.

Single-threaded CPU (``torch.set_num_threads(1)``), default network size (``FlowConfig()``),
state dimension 30, chunks 16 x 16, untrained weights (timing does not depend on them).
Prints one JSON object::

    {"rows": [{"n": 1, "p50_ms": ..., "p99_ms": ..., "cpu_p50_ms": ...}, ...],
     "ratio_16_to_1": p50(16) / p50(1), "cpu_ratio_16_to_1": ..., ...}

``p50_ms``/``p99_ms`` are wall-clock; ``cpu_p50_ms`` is the sampling thread's CPU time, which a
busy shared machine disturbs less (it still pays for caches that other processes evict).

The goal (issue: cheap candidates for reranking) is ``ratio_16_to_1 <= 2``.

Usage: ``python benchmarks/flow_sample_latency.py [--repeats 500] [--warmup 30] [--num-steps K]``
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import torch
from tensordict import TensorDict

from rl.policies.flow import FlowChunkPolicy, FlowConfig

STATE_DIM, CHUNK_LEN, ACTION_DIM = 30, 16, 16


def make_obs(batch: int = 1, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    pose = torch.randn(batch, 16, generator=g)
    for sl in (slice(3, 7), slice(11, 15)):
        pose[:, sl] = pose[:, sl] / pose[:, sl].norm(dim=-1, keepdim=True)
    return TensorDict(
        {"observation": TensorDict({"state": torch.randn(batch, STATE_DIM, generator=g), "pose": pose}, [batch])},
        [batch],
    )


def time_interleaved(
    policy: FlowChunkPolicy, obs: TensorDict, ns: tuple[int, ...], repeats: int, warmup: int
) -> dict[int, tuple[list[float], list[float]]]:
    """Per ``n``: (wall ms, thread CPU ms) of each ``sample(obs, n)``. The sizes are taken in
    turn within each repeat, so that a slow phase of a shared machine falls on every ``n``
    alike; thread CPU time leaves out the time the OS ran other processes instead."""
    for _ in range(warmup):
        for n in ns:
            policy.sample(obs, n)
    out: dict[int, tuple[list[float], list[float]]] = {n: ([], []) for n in ns}
    for _ in range(repeats):
        for n in ns:
            t0, c0 = time.perf_counter(), time.thread_time()
            policy.sample(obs, n)
            out[n][0].append((time.perf_counter() - t0) * 1e3)
            out[n][1].append((time.thread_time() - c0) * 1e3)
    return out


def percentile(xs: list[float], q: float) -> float:
    return float(torch.tensor(xs).quantile(q))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=500)
    ap.add_argument("--warmup", type=int, default=30)
    ap.add_argument("--num-steps", type=int, default=FlowConfig().num_steps)
    args = ap.parse_args()

    torch.set_num_threads(1)
    torch.manual_seed(0)
    cfg = FlowConfig(num_steps=args.num_steps, device="cpu")
    policy = FlowChunkPolicy(cfg, state_dim=STATE_DIM, chunk_len=CHUNK_LEN, action_dim=ACTION_DIM, has_pose=True).eval()
    obs = make_obs()
    ns = (1, 16, 64)
    samples = time_interleaved(policy, obs, ns, args.repeats, args.warmup)
    rows = [
        {
            "n": n,
            "p50_ms": round(percentile(samples[n][0], 0.5), 4),
            "p99_ms": round(percentile(samples[n][0], 0.99), 4),
            "cpu_p50_ms": round(percentile(samples[n][1], 0.5), 4),
        }
        for n in ns
    ]
    p50 = {r["n"]: r["p50_ms"] for r in rows}
    cpu50 = {r["n"]: r["cpu_p50_ms"] for r in rows}
    params = sum(p.numel() for p in policy.net.parameters())
    print(
        json.dumps(
            {
                "rows": rows,
                "ratio_16_to_1": round(p50[16] / p50[1], 3),
                "cpu_ratio_16_to_1": round(cpu50[16] / cpu50[1], 3),
                "goal_ratio_16_to_1": 2.0,
                "config": {
                    "hidden": cfg.hidden,
                    "depth": cfg.depth,
                    "num_steps": cfg.num_steps,
                    "state_dim": STATE_DIM,
                    "chunk_len": CHUNK_LEN,
                    "action_dim": ACTION_DIM,
                    "params": params,
                },
                "threads": torch.get_num_threads(),
                "torch": torch.__version__,
                "cpu": platform.processor() or platform.machine(),
            }
        )
    )


if __name__ == "__main__":
    main()
