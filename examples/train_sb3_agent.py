"""Train a Stable-Baselines3 agent on a gymnasium task: the learned base of the SB3 worked example.

    python examples/train_sb3_agent.py --algo sac --env Reacher-v5 --steps 50000 --out runs/reacher_sac.zip

Then collect its rollouts, train a critic on them and rerank it (README, "An SB3 agent as the base").
"""

from __future__ import annotations

import argparse
import json
import time

import gymnasium as gym
import torch
from stable_baselines3 import PPO, SAC, TD3
from stable_baselines3.common.evaluation import evaluate_policy


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--algo", choices=("sac", "td3", "ppo"), default="sac")
    ap.add_argument("--env", default="Reacher-v5")
    ap.add_argument("--steps", type=int, default=50_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    torch.set_num_threads(1)
    algo = {"sac": SAC, "td3": TD3, "ppo": PPO}[args.algo]
    t0 = time.time()
    model = algo("MlpPolicy", gym.make(args.env), seed=args.seed, device="cpu", verbose=0)
    model.learn(args.steps)
    model.save(args.out)
    mean, std = evaluate_policy(model, gym.make(args.env), n_eval_episodes=20, deterministic=True)
    print(
        json.dumps(
            {
                "algo": args.algo,
                "env": args.env,
                "steps": args.steps,
                "seconds": round(time.time() - t0, 1),
                "deterministic_return_mean": mean,
                "deterministic_return_std": std,
                "out": args.out,
            }
        )
    )


if __name__ == "__main__":
    main()
