"""Measure a trained critic's within-state ranking again, on another budget, without retraining it.

    python tools/estimate_within_state.py runs/reacher_mc --states 40 --rollouts 4 --common-noise [--write]

``rerank-train-critic`` estimates the within-state ranking once, on ``within_state.*`` (default
20 held-out states, 2 rollouts, independent continuation noise). Where that estimate cannot
exclude random, a larger budget or common random numbers narrow its intervals; this reruns
:func:`rl.critics.within_state.estimate` on the run folder's critic, its dataset and its held-out
episodes (from ``metrics.json``), prints the line the training prints, and with ``--write`` puts
the new estimate into ``critic.pt`` (which the safe selector's gate reads) and ``metrics.json``
(the previous one kept as ``within_state_previous``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", type=Path, help="a rerank-train-critic output folder (critic.pt and metrics.json)")
    ap.add_argument("--dataset", default=None, help="the critic's dataset folder, if it moved since training")
    ap.add_argument("--states", type=int, default=20)
    ap.add_argument("--n", type=int, default=16)
    ap.add_argument("--rollouts", type=int, default=2)
    ap.add_argument("--common-noise", action="store_true", help="a state's candidates share continuation noise")
    ap.add_argument("--seed", type=int, default=None, help="default: the training run's seed")
    ap.add_argument("--write", action="store_true", help="save the estimate into critic.pt and metrics.json")
    args = ap.parse_args(argv)
    ckpt, metrics_path = args.run / "critic.pt", args.run / "metrics.json"
    for p in (ckpt, metrics_path):
        if not p.is_file():
            print(f"estimate_within_state: {p} not found: pass a rerank-train-critic out= folder", file=sys.stderr)
            return 2
    if min(args.states, args.n - 1, args.rollouts) < 1:
        print("estimate_within_state: --states and --rollouts must be at least 1 and --n at least 2", file=sys.stderr)
        return 2
    metrics = json.loads(metrics_path.read_text())
    dataset = args.dataset or metrics.get("dataset")
    if not isinstance(dataset, str):
        print(
            "estimate_within_state: the critic was trained on several datasets: the estimate needs one (--dataset)",
            file=sys.stderr,
        )
        return 2

    from rl.critics import load
    from rl.critics.fit import print_within_state
    from rl.critics.within_state import WithinStateConfig, estimate, summary
    from rl.data.dataset import EpisodeDataset
    from rl.outputs import write_json

    critic = load(ckpt)
    ds = EpisodeDataset.open(dataset)
    if ds.hash != metrics.get("dataset_hash"):
        print(f"estimate_within_state: {dataset} is not the data {ckpt} was trained on (dataset hash differs)", file=sys.stderr)
        return 2
    seed = int(args.seed if args.seed is not None else (metrics.get("config") or {}).get("seed", 0))
    cfg = WithinStateConfig(states=args.states, n=args.n, rollouts=args.rollouts, common_noise=args.common_noise)
    ws = estimate(critic, ds, metrics["val_episodes"], cfg, seed=seed)
    print_within_state(ws, who=f"critic {critic.name}")
    print(json.dumps({k: v for k, v in ws.items() if k != "example"}))
    if args.write:
        critic.within_state = summary(ws)
        critic.save(ckpt, dataset_hash=ds.hash)
        if "within_state" in metrics:
            metrics["within_state_previous"] = metrics["within_state"]
        metrics["within_state"] = ws
        write_json(metrics_path, metrics)
        print(f"written: {ckpt}, {metrics_path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
