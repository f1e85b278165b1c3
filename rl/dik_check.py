"""``rerank-dik-check``: the FK/DIK round-trip check, on random joints or a recorded dataset."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from rl.robot.dik import DIKConfig, DifferentialIK
from rl.robot.kinematics import DualArmKinematics
from rl.robot.roundtrip import format_table, random_joint_pairs, roundtrip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="rerank-dik-check", description=__doc__)
    parser.add_argument("--samples", type=int, default=20000, help="random (q, a) pairs to check")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=None, help="write the figures here as JSON")
    parser.add_argument(
        "--dataset",
        type=Path,
        default=None,
        help="check recorded (joints, action) steps of an episode dataset instead of random joints",
    )
    parser.add_argument("--threads", type=int, default=1, help="torch threads (throughput is quoted for 1)")
    parser.add_argument("--orientation-weight", type=float, default=DIKConfig.orientation_weight)
    parser.add_argument("--iterations", type=int, default=DIKConfig.iterations)
    parser.add_argument("--damping", type=float, default=DIKConfig.damping)
    args = parser.parse_args(argv)
    if args.samples < 1:
        parser.error("--samples must be >= 1")
    torch.set_num_threads(args.threads)
    kin = DualArmKinematics()
    ik = DifferentialIK(
        kin, DIKConfig(orientation_weight=args.orientation_weight, iterations=args.iterations, damping=args.damping)
    )
    if args.dataset is not None:
        from rl.data.dataset import EpisodeDataset  # the CLI sits above rl.data; rl.robot does not

        steps = EpisodeDataset.open(args.dataset).steps()
        q, a = steps["observation", "joints"], steps["action"]
        if q.shape[0] > args.samples:
            pick = torch.randperm(q.shape[0], generator=torch.Generator().manual_seed(args.seed))[: args.samples]
            q, a = q[pick], a[pick]
        q, a = q.to(torch.float64), torch.clamp(a.to(torch.float64), kin.lower, kin.upper)
    else:
        q, a = random_joint_pairs(kin, args.samples, seed=args.seed)
    report = roundtrip(kin, ik, q, a).report()
    report["source"] = str(args.dataset) if args.dataset else "random"
    report["threads"] = args.threads
    print(format_table(report))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
