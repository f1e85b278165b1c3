"""Critic training throughput and decision-time scoring latency; prints one JSON object.

Training: the MC critic (default K = 5 members, 2 x 256, MSE) on a synthetic decision dataset
shaped like the real one (S = 30 state, 16D pose, 12 joints, chunks T = 16 x D = 16, 20k rows)
for a few seconds with ``torch.set_num_threads(2)``; ``samples_per_s`` counts rows through the
optimiser per second (validation excluded), each row updating all K members.

Latency: ``critic.score(obs, chunks)`` for one state (B = 1) and n in {4, 16, 64} candidates on
one thread, the whole call (input checks, normalisation, features, forward), p50 / p99 in ms;
the same for the latent plan critic (posterior encoder + twin Q), whose weights do not change
its cost.

    python benchmarks/critic_train_throughput.py [--seconds 5] [--rows 20000] [--loss mse]
"""

from __future__ import annotations

import argparse
import json
import os
import time

# On a shared 2-core machine OpenMP's default spin-waiting makes a second intra-op thread
# collapse throughput (measured: 544 vs 7,680 samples/s at load 4); overridable from the shell.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import torch  # noqa: E402  (after the OpenMP setting)
from tensordict import TensorDict  # noqa: E402

from rl import keys  # noqa: E402
from rl.critics import CQLLatentConfig, MCConfig, OfflineCritic, build_critic, train_critic  # noqa: E402


def synthetic_decisions(rows: int, state_dim: int, chunk_len: int, action_dim: int, seed: int = 0) -> TensorDict:
    """Random decision rows with the real dataset's shapes and a learnable return."""
    g = torch.Generator().manual_seed(seed)
    state = torch.randn(rows, state_dim, generator=g)
    pose = torch.randn(rows, keys.POSE_DIM, generator=g) * 0.1
    chunk = pose[:, None, :action_dim] + 0.05 * torch.randn(rows, chunk_len, action_dim, generator=g).cumsum(1)
    rtg = torch.tanh(state[:, :4].sum(-1)) + (chunk[:, -1, :3] - pose[:, None, :3].squeeze(1)).norm(dim=-1)
    return TensorDict(
        {
            keys.OBS: {"state": state, "pose": pose, "joints": torch.randn(rows, keys.JOINT_DIM, generator=g)},
            keys.CHUNK: chunk,
            keys.RETURN_TO_GO: rtg,
            keys.SUCCESS: rtg > rtg.median(),
            keys.EPISODE: torch.arange(rows) // 20,
        },
        batch_size=[rows],
    )


def score_latency(critic: OfflineCritic, obs: TensorDict, n: int, iters: int) -> dict[str, float]:
    """p50 / p99 wall time of ``critic.score`` for ``B = 1`` and ``n`` candidates, in ms."""
    lay = critic.layout
    chunks = torch.randn(1, n, lay.chunk_len, lay.action_dim)
    for _ in range(20):
        critic.score(obs, chunks)
    times = []
    for _ in range(iters):
        start = time.perf_counter()
        critic.score(obs, chunks)
        times.append(time.perf_counter() - start)
    t = torch.tensor(times) * 1e3
    return {"p50": round(float(t.quantile(0.5)), 4), "p99": round(float(t.quantile(0.99)), 4)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="target training time")
    ap.add_argument("--rows", type=int, default=20_000)
    ap.add_argument("--state-dim", type=int, default=30)
    ap.add_argument("--chunk-len", type=int, default=16)
    ap.add_argument("--action-dim", type=int, default=16)
    ap.add_argument("--ensemble", type=int, default=5)
    ap.add_argument("--hidden", type=int, nargs="+", default=[256, 256])
    ap.add_argument("--loss", choices=["mse", "hl_gauss"], default="mse")
    ap.add_argument("--batch-size", type=int, default=256)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--latency-iters", type=int, default=500)
    args = ap.parse_args()

    torch.set_num_threads(args.threads)
    data = synthetic_decisions(args.rows + 2_000, args.state_dim, args.chunk_len, args.action_dim)
    train, val = data[: args.rows], data[args.rows :]
    base = dict(
        ensemble_size=args.ensemble,
        hidden_sizes=args.hidden,
        loss=args.loss,
        batch_size=args.batch_size,
        device="cpu",
        lr=1e-3,
    )
    # one short epoch to size the run, then enough epochs to fill --seconds
    _, probe = train_critic(MCConfig(**base, epochs=1), train[:4096], val, progress=False)
    epochs = max(1, round(args.seconds * probe["train_samples_per_s"] / args.rows))
    critic, metrics = train_critic(MCConfig(**base, epochs=epochs), train, val, progress=False, task="synthetic")

    torch.set_num_threads(1)
    obs = val[:1]
    latency = {str(n): score_latency(critic, obs, n, args.latency_iters) for n in (4, 16, 64)}
    latent = build_critic(CQLLatentConfig(hidden_sizes=args.hidden, device="cpu"), critic.layout)
    latent.fit_statistics(train)
    latent.eval()
    latent_latency = {str(n): score_latency(latent, obs, n, args.latency_iters) for n in (4, 16, 64)}

    print(
        json.dumps(
            {
                "critic": "mc",
                "ensemble": args.ensemble,
                "loss": args.loss,
                "hidden_sizes": args.hidden,
                "rows": args.rows,
                "state_dim": args.state_dim,
                "chunk_len": args.chunk_len,
                "action_dim": args.action_dim,
                "batch_size": args.batch_size,
                "threads": args.threads,
                "epochs": epochs,
                "train_seconds": round(metrics["train_time_s"], 3),
                "samples_per_s": round(metrics["train_samples_per_s"], 1),
                "val_r2": round(metrics["val_r2"], 4),
                "score_threads": 1,
                "score_latency_ms": latency,
                "cql_latent_score_latency_ms": latent_latency,
                "torch": str(torch.__version__),
                "device": "cpu",
                "cpu_count": os.cpu_count(),
                "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY"),
                "loadavg_1min_at_end": round(os.getloadavg()[0], 2),  # shared machine: read the numbers with this
            }
        )
    )


if __name__ == "__main__":
    main()
