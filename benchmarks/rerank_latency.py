"""Decision latency of the reranked policy against the base policy alone. Prints JSON.

    python benchmarks/rerank_latency.py [--repeats 300]

One torch thread, batch of one observation, flow policy (default size) as the base. Rows:
``critic: none`` (the base drawing one chunk), then N in {4, 16, 64} for the MC critic
(ensemble of 5) and the latent-plan critic. Goal (issue): reranked N=16 <= 1.25x the base and
p99 < 5 ms for the MLP critics.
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
from rl.critics.layout import ObsLayout
from rl.policies.flow import FlowChunkPolicy, FlowConfig
from rerank.policy import RerankedPolicy

S, T, D = 36, 16, 16


def synthetic_decisions(n: int = 512) -> TensorDict:
    g = torch.Generator().manual_seed(0)
    obs = TensorDict({"state": torch.randn(n, S, generator=g), "pose": torch.randn(n, D, generator=g),
                      "joints": torch.randn(n, 12, generator=g)}, [n])
    return TensorDict({keys.OBS: obs, keys.NEXT_OBS: obs.clone(), keys.CHUNK: torch.randn(n, T, D, generator=g),
                       keys.RETURN_TO_GO: torch.rand(n, generator=g), keys.REWARD_K: torch.rand(n, generator=g),
                       keys.EXEC_LEN: torch.full((n,), 8), keys.DONE_K: torch.zeros(n, dtype=torch.bool),
                       keys.SUCCESS: torch.rand(n, generator=g) > 0.5, keys.EPISODE: torch.arange(n) // 10,
                       keys.DECISION_T: (torch.arange(n) % 10) * 8, keys.VARIANT: torch.zeros(n, dtype=torch.long)}, [n])


def timed(fn, repeats: int) -> tuple[float, float]:
    for _ in range(20):
        fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t) * 1e3)
    return float(np.percentile(times, 50)), float(np.percentile(times, 99))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=300)
    args = ap.parse_args()
    torch.set_num_threads(1)
    td = synthetic_decisions()
    layout = ObsLayout.from_decisions(td, task="bench")
    flow = FlowChunkPolicy(FlowConfig(), state_dim=S, chunk_len=T, action_dim=D, has_pose=True, task="bench").eval()
    critics = {}
    for name in ("mc", "cql_latent"):
        c = build_critic(CriticConfig(name=name, ensemble_size=5), layout)
        c.fit_statistics(td)
        critics[name] = c.eval()
    obs = td[:1].select(keys.OBS)
    rows = []
    with torch.inference_mode():
        p50, p99 = timed(lambda: flow.sample(obs, 1), args.repeats)
        base = p50
        rows.append({"critic": "none", "n": 1, "p50_ms": p50, "p99_ms": p99, "ratio_to_base": 1.0})
        for name, critic in critics.items():
            for n in (4, 16, 64):
                pol = RerankedPolicy(flow, critic, n=n)
                p50, p99 = timed(lambda: pol.sample(obs, 1), args.repeats)
                rows.append({"critic": name, "n": n, "p50_ms": p50, "p99_ms": p99, "ratio_to_base": p50 / base})
    print(json.dumps({"rows": rows, "threads": 1, "base": "flow (default FlowConfig)", "goal": {"n16_ratio": 1.25, "p99_ms": 5.0}}, indent=2))


if __name__ == "__main__":
    main()
