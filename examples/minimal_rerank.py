"""chunk-rerank in one file, through the public API, top to bottom.

A base policy proposes action chunks (16 steps of camera-frame pose targets); some of its
samples succeed and some fail. A critic trained offline on the policy's own rewarded rollouts
predicts the return of each chunk, and at deployment the reranked policy draws N chunks per
decision, keeps the one the critic scores highest and executes it through differential IK.

    1. collect rewarded episodes of the base policy on seen task variants
    2. train a Monte Carlo return critic, holding out whole episodes
    3. wrap base and critic into a RerankedPolicy
    4. run base and reranked from the same unseen start states and compare, paired

    python examples/minimal_rerank.py                       # about 3 minutes on 2 cores
    python examples/minimal_rerank.py --episodes 24 --eval-episodes 8 --epochs 2   # a smoke run
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from rl import keys
from rl.critics import MCConfig, train_critic
from rl.data.rollout import EpisodeRecord, RolloutRunner, episode_spec
from rl.envs.env import make_env
from rl.policies.scripted import make_scripted
from rerank import metrics
from rerank.policy import RerankedPolicy

TASK = "lift_cube"  # the left arm grasps a cube of random size, mass and pose and lifts it 4 cm


def run_episodes(policy, specs, variant_set: str, noise_seed: int, num_envs: int) -> list[EpisodeRecord]:
    """Episodes of ``policy`` from the given start specs, in receding horizon: every 8 steps the
    policy proposes a 16-step chunk and the env executes its first 8 (through DIK)."""
    env = make_env(TASK, num_envs=min(num_envs, len(specs)), variant_set=variant_set)
    runner = RolloutRunner(env, policy, replan_every=8, gamma=0.99, align_decisions=True, noise_seed=noise_seed)
    records: list[EpisodeRecord] = []
    runner.run(specs, records.append)
    return sorted(records, key=lambda r: r.episode)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=800, help="training episodes (seen variants)")
    ap.add_argument("--eval-episodes", type=int, default=100, help="paired evaluation starts (unseen variants)")
    ap.add_argument("--n", type=int, default=16, help="candidate chunks per decision")
    ap.add_argument("--epochs", type=int, default=50)
    ap.add_argument("--envs", type=int, default=32, help="simulations stepped together")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(1)
    t0 = time.time()

    # 1. The base policy: a scripted phase machine whose grasp offsets, heights, yaw and timing are
    #    random draws, so about half of its samples grasp the cube. Any object with
    #    sample(obs, n) -> [B, n, T, 16], chunk_len and action_dim would do (a VLA, a flow policy).
    base = make_scripted(TASK, noise=1.0, seed=args.seed)
    train_specs = [episode_spec(TASK, "seen", args.seed, e) for e in range(args.episodes)]
    records = run_episodes(base, train_specs, "seen", noise_seed=args.seed, num_envs=args.envs)
    success = np.mean([r.success for r in records])
    print(f"[1] collected {len(records)} episodes on seen variants: base success {success:.2f}")

    # 2. The critic regresses the discounted return-to-go observed after each chunk decision. Hold
    #    out whole episodes (rows of one episode are correlated: a row split would leak).
    decisions = torch.cat([r.decisions for r in records])
    held_out = torch.isin(decisions[keys.EPISODE], torch.arange(0, args.episodes, 5))
    train, val = decisions[~held_out], decisions[held_out]
    critic, report = train_critic(MCConfig(epochs=args.epochs, seed=args.seed), train, val, task=TASK, progress=False)
    print(
        f"[2] critic on {int(held_out.sum())} held-out decisions: Spearman {report['val_spearman']:.3f} "
        f"(ties allow at most {report['val_spearman_ceiling']:.3f}), success AUROC {report['val_auroc']:.3f}"
    )

    # 3. The reranked policy is itself a chunk policy: N candidates; the default safe selector
    #    executes the critic's pick where it is confidently better than the base's own draw.
    reranked = RerankedPolicy(base, critic, n=args.n)
    print(f"[3] reranked policy: {args.n} candidates per decision, the critic's pick where it beats the base's own draw")

    # 4. Paired evaluation on unseen variants: both arms start episode e from the same state
    #    (checked by the digest of the simulator state, not assumed), with independent noise.
    starts = [episode_spec(TASK, "unseen", args.seed + 1_000_003, e) for e in range(args.eval_episodes)]
    arm_base = run_episodes(base, starts, "unseen", noise_seed=1, num_envs=args.envs)
    arm_reranked = run_episodes(reranked, starts, "unseen", noise_seed=2, num_envs=args.envs)
    assert [r.start_digest for r in arm_base] == [r.start_digest for r in arm_reranked], "the arms are not paired"
    s_base = np.array([r.success for r in arm_base])
    s_rer = np.array([r.success for r in arm_reranked])
    print(f"[4] {len(starts)} paired unseen starts:")
    for name, s in (("base", s_base), (f"reranked-of-{args.n}", s_rer)):
        lo, hi = metrics.wilson_interval(int(s.sum()), len(s))
        print(f"    {name:<14} success {s.mean():.3f}  95% CI [{lo:.3f}, {hi:.3f}]")
    test = metrics.mcnemar(s_base, s_rer)
    print(
        f"    difference {s_rer.mean() - s_base.mean():+.3f}, McNemar p {test['p_value']:.2g} ({time.time() - t0:.0f} s in all)"
    )


if __name__ == "__main__":
    main()
