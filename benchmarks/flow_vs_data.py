"""Does a learned chunk policy reproduce the policy that produced its data? Prints JSON.

    python benchmarks/flow_vs_data.py --policy RUN/policy.pt --dataset data/lift_scripted [--states 400 --n 32]

At decision states of the dataset, training episodes and held-out episodes apart (the split
rerank-train-policy uses), ``n`` chunks of the learned policy are set against ``n`` chunks of
the data's own policy (the manifest's policy config, e.g. the scripted one) drawn at the same
states: the mean pairwise distance of the candidates (their diversity; its ratio is the issue's
0.7x-1.3x figure), and for lift_cube, per phase of the grasp (approach, committed descent,
closed), how far the mean end of the executed part (step ``replan_every``) lies from the data's
and how widely each policy's ends spread around their own mean. A flow that smears a grasp the
data always repeats shows a spread where the data has none; one that misses it shows a gap.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from rl import keys
from rl.data.dataset import EpisodeDataset
from rl.envs.lift_cube import LiftCubeSim
from rl.policies.flow import FlowChunkPolicy, mean_pairwise_distance
from rl.policies.loading import build_policy
from rl.policies.noise import with_row_seeds
from rl.policies.scripted_base import state_block
from rl.robot.model import ROBOT_XML
from rl.robot.pose import camera_frame, camera_to_world_position

PHASES = ("approach", "descent", "closed")


def lift_phases(obs, r_wc, o_wc) -> torch.Tensor:
    """0 approach (not yet committed), 1 committed descent (open, within the commit radius and below
    the pre-grasp height), 2 closed: the scripted lift policy's own phase rule, read off the observation."""
    state = obs[keys.STATE].double()
    cube = state_block(LiftCubeSim, state, "cube_pos")
    tool = camera_to_world_position(r_wc, o_wc, obs[keys.POSE][:, :3].double())
    near = (tool[:, :2] - cube[:, :2]).norm(dim=-1) < 0.10
    low = tool[:, 2] < cube[:, 2] + 0.06
    closed = obs[keys.POSE][:, 7] < 0.6
    return torch.where(closed, 2, torch.where(near & low, 1, 0))


def compare(flow, data_policy, rows, n: int, step: int, seed: int, r_wc, o_wc, task: str) -> dict:
    obs = rows.select(keys.OBS)
    ids = list(range(rows.shape[0]))
    with torch.no_grad():
        data = data_policy.sample(with_row_seeds(obs, [seed * 10**6 + i for i in ids]), n)
        learned = flow.sample(with_row_seeds(obs, [(seed + 1) * 10**6 + i for i in ids]), n)
    div_data = np.array([mean_pairwise_distance(data[i]) for i in ids])
    div_flow = np.array([mean_pairwise_distance(learned[i]) for i in ids])
    out = {
        "states": len(ids),
        "mean_pairwise_distance_data": float(div_data.mean()),
        "mean_pairwise_distance_flow": float(div_flow.mean()),
        "diversity_ratio": float(div_flow.mean() / div_data.mean()),
    }
    if task != "lift_cube":
        return out
    phase = lift_phases(obs, r_wc, o_wc)
    cube = state_block(LiftCubeSim, obs[keys.STATE].double(), "cube_pos")
    ends = {
        name: camera_to_world_position(r_wc, o_wc, c[:, :, step - 1, :3].double()) - cube[:, None]
        for name, c in (("data", data), ("flow", learned))
    }
    for p, name in enumerate(PHASES):
        m = phase == p
        if not m.any():
            continue
        a, b = ends["data"][m], ends["flow"][m]
        out[name] = {
            "states": int(m.sum()),
            "end_gap_cm": float((a.mean(1) - b.mean(1)).norm(dim=-1).mean() * 100),
            "end_spread_data_cm": float(a.std(1).norm(dim=-1).mean() * 100),
            "end_spread_flow_cm": float(b.std(1).norm(dim=-1).mean() * 100),
            "gripper_gap": float((data[m][:, :, step - 1, 7].mean(1) - learned[m][:, :, step - 1, 7].mean(1)).abs().mean()),
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", required=True)
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--states", type=int, default=400)
    ap.add_argument("--n", type=int, default=32)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--temperature", type=float, default=None)
    args = ap.parse_args()
    torch.set_num_threads(2)
    ds = EpisodeDataset.open(args.dataset)
    flow = FlowChunkPolicy.load(args.policy, temperature=args.temperature)
    data_policy = build_policy(dict(ds.manifest["policy"]), seed=args.seed)
    import mujoco

    r_wc, o_wc = camera_frame(mujoco.MjModel.from_xml_path(str(ROBOT_XML)))
    split = ds.split(by="episode", val_fraction=0.1, seed=args.seed)  # rerank-train-policy's hold-out
    g = torch.Generator().manual_seed(args.seed)
    result = {"policy": args.policy, "dataset": args.dataset, "n": args.n, "temperature": flow.temperature}
    for name, td in (("train", split.train), ("held_out", split.val)):
        rows = td[torch.randperm(td.shape[0], generator=g)[: args.states]]
        result[name] = compare(flow, data_policy, rows, args.n, int(ds.manifest["replan_every"]), args.seed, r_wc, o_wc, ds.task)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
