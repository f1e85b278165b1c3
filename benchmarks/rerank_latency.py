"""Decision latency of the reranked policy against the base policy alone. Prints JSON.

    python benchmarks/rerank_latency.py [--repeats 300] [--rounds 5] [--policy flow.pt] [--critic critic.pt]

One torch thread, batch of one lift_cube observation, the flow policy as the base (the default
FlowConfig in the task's object frame, or ``--policy``: the network size is what matters, the
weights do not change the time). Rows: ``critic: none`` (the base drawing one chunk), then N in
{1, 4, 16, 64} for the MC critic (its default config, or ``--critic``) and the latent-plan
critic. Goal (issue): reranked N=16 p99 < 5 ms; each reranked row also gives the base's share
(``sample_p50_ms``: drawing the N candidates) and the critic's (``score_p50_ms``).

Each configuration is timed in ``--rounds`` blocks of consecutive decisions (a few untimed
warm-up calls first, so each block runs with the caches that configuration keeps warm), the
blocks of all configurations taken in turn: a slow phase of a shared machine then falls on
every row alike instead of on whichever row it happened to hit. ``p50_ms``/``p99_ms`` are
wall-clock over all blocks, ``cpu_p50_ms`` the thread's CPU time (which leaves out time the OS
gave to other processes). Reranked rows also carry the parts timed alone: ``sample_p50_ms``
(the base drawing the N candidates) and ``score_p50_ms`` (the critic scoring them).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch
from tensordict import TensorDict

from rl import keys
from rl.critics import CriticConfig, build_critic
from rl.critics import load as load_critic
from rl.envs.lift_cube import LiftCubeSim
from rl.policies.features import task_frame, with_task_frame
from rl.policies.flow import FlowChunkPolicy, FlowConfig
from rl.policies.layout import ObsLayout
from rerank.policy import RerankedPolicy

S, T, D = LiftCubeSim.state_dim(), 16, 16
NAMES = [f"{n}[{i}]" for n, size in LiftCubeSim.state_layout for i in range(size)]


def synthetic_decisions(n: int = 512) -> TensorDict:
    g = torch.Generator().manual_seed(0)
    obs = TensorDict(
        {
            "state": torch.randn(n, S, generator=g),
            "pose": torch.randn(n, D, generator=g),
            "joints": torch.randn(n, 12, generator=g),
        },
        [n],
    )
    return TensorDict(
        {
            keys.OBS: obs,
            keys.NEXT_OBS: obs.clone(),
            keys.CHUNK: torch.randn(n, T, D, generator=g),
            keys.RETURN_TO_GO: torch.rand(n, generator=g),
            keys.REWARD_K: torch.rand(n, generator=g),
            keys.EXEC_LEN: torch.full((n,), 8),
            keys.DONE_K: torch.zeros(n, dtype=torch.bool),
            keys.SUCCESS: torch.rand(n, generator=g) > 0.5,
            keys.EPISODE: torch.arange(n) // 10,
            keys.DECISION_T: (torch.arange(n) % 10) * 8,
            keys.VARIANT: torch.zeros(n, dtype=torch.long),
        },
        [n],
    )


def timed_blocks(fns: dict, repeats: int, rounds: int, warmup: int = 20) -> dict:
    """Per name: (wall ms, thread CPU ms) of each timed call, ``rounds`` blocks per function
    taken in turn (see the module docstring)."""
    out = {name: ([], []) for name in fns}
    per_block = max(1, repeats // rounds)
    for name, fn in fns.items():
        for _ in range(warmup):
            fn()
    for _ in range(rounds):
        for name, fn in fns.items():
            for _ in range(3):
                fn()
            wall, cpu = out[name]
            for _ in range(per_block):
                t, c = time.perf_counter(), time.thread_time()
                fn()
                wall.append((time.perf_counter() - t) * 1e3)
                cpu.append((time.thread_time() - c) * 1e3)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=300)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--policy", help="a flow checkpoint (default: an untrained FlowConfig() policy)")
    ap.add_argument("--critic", help="an MC critic checkpoint (default: an untrained MCConfig() critic)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    td = synthetic_decisions()
    layout = ObsLayout.from_decisions(td, task="lift_cube", state_names=NAMES)
    if args.policy:
        flow = FlowChunkPolicy.load(args.policy)
    else:
        flow = FlowChunkPolicy(with_task_frame(FlowConfig(device="cpu"), task_frame("lift_cube")), layout).eval()
    critics = {}
    for name in ("mc", "cql_latent"):
        if name == "mc" and args.critic:
            critics[name] = load_critic(args.critic)
            continue
        c = build_critic(CriticConfig.from_dict({"name": name}), layout)
        c.fit_statistics(td)
        critics[name] = c.eval()
    obs = td[:1].select(keys.OBS)
    ns = (1, 4, 16, 64)
    fns = {("none", 1): lambda: flow.sample(obs, 1)}
    parts = {}
    with torch.inference_mode():
        for name, critic in critics.items():
            for n in ns:
                pol = RerankedPolicy(flow, critic, n=n)
                fns[(name, n)] = lambda pol=pol: pol.sample(obs, 1)
        for n in ns:
            parts[("sample", n)] = lambda n=n: flow.sample(obs, n)
            cands = flow.sample(obs, n)
            for name, critic in critics.items():
                parts[("score", name, n)] = lambda critic=critic, cands=cands: critic.score(obs, cands)
        times = timed_blocks(fns, args.repeats, args.rounds)
        part_times = timed_blocks(parts, args.repeats // 2, args.rounds)
    p50 = {k: float(np.percentile(w, 50)) for k, (w, _) in times.items()}
    base = p50[("none", 1)]
    rows = []
    for (name, n), (wall, cpu) in times.items():
        row = {
            "critic": name,
            "n": n,
            "p50_ms": p50[(name, n)],
            "p99_ms": float(np.percentile(wall, 99)),
            "ratio_to_base": p50[(name, n)] / base,
            "cpu_p50_ms": float(np.percentile(cpu, 50)),
        }
        if name != "none":
            row["sample_p50_ms"] = float(np.percentile(part_times[("sample", n)][0], 50))
            row["score_p50_ms"] = float(np.percentile(part_times[("score", name, n)][0], 50))
        rows.append(row)
    print(
        json.dumps(
            {
                "rows": rows,
                "threads": 1,
                "base": args.policy or "flow (FlowConfig(), object frame)",
                "flow": {
                    "hidden": flow.cfg.hidden,
                    "blocks": flow.cfg.blocks,
                    "num_steps": flow.cfg.num_steps,
                    "params": sum(p.numel() for p in flow.net.parameters()),
                },
                "goal": {"reranked_n16_p99_ms": 5.0},
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
