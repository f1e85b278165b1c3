"""Are a flow policy's samples for one state diverse like the data's? Prints JSON.

    python benchmarks/flow_diversity.py --policy outputs/.../policy.pt --dataset data/lift_scripted [--states 64 --n 16]

On held-out decision states of the dataset, the mean pairwise distance between ``n`` flow
samples (positions of both tools, all chunk steps) against that of ``n`` samples of the policy
that produced the data (the manifest's policy config, e.g. the scripted one).
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from rl import keys
from rl.policies.loading import build_policy
from rl.data import EpisodeDataset
from rl.policies.flow import FlowChunkPolicy, mean_pairwise_distance


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--policy", required=True)
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--states", type=int, default=64)
    ap.add_argument("--n", type=int, default=16)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--temperature", type=float, default=1.0, help="flow sampling temperature (scales the initial noise)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    ds = EpisodeDataset.open(args.dataset)
    split = ds.split(by="episode", val_fraction=0.1, seed=args.seed)  # the flow trainer's default hold-out
    g = torch.Generator().manual_seed(args.seed)
    rows = split.val[torch.randperm(split.val.shape[0], generator=g)[: args.states]]
    flow = FlowChunkPolicy.load(args.policy)
    flow.temperature = args.temperature
    data_policy = build_policy(dict(ds.manifest["policy"]), seed=args.seed)
    obs = rows.select(keys.OBS)
    with torch.no_grad():
        f = flow.sample(obs, args.n)
        d = data_policy.sample(obs, args.n)
    flow_div = [mean_pairwise_distance(f[i]) for i in range(f.shape[0])]
    data_div = [mean_pairwise_distance(d[i]) for i in range(d.shape[0])]
    print(json.dumps({"states": int(f.shape[0]), "n": args.n, "temperature": args.temperature,
                      "flow_mean_pairwise_distance": float(np.mean(flow_div)),
                      "data_policy_mean_pairwise_distance": float(np.mean(data_div)),
                      "ratio": float(np.mean(flow_div) / np.mean(data_div))}, indent=2))


if __name__ == "__main__":
    main()
