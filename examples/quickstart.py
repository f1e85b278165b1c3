"""Quickstart: rerank your own chunk policy, in Python, top to bottom.

Collect rewarded episodes of a base policy, train a critic on them, wrap your policy with the
critic, and run a loop of episodes on unseen task variants, base and reranked from the same
starts. The README's "Python quickstart" is this file (a test checks they are the same).

    python examples/quickstart.py                   # the sizes below: some minutes on 2 cores
    python examples/quickstart.py 60 2 8            # a smoke run: episodes, critic epochs, eval starts
"""

import sys

import torch
from tensordict import TensorDict

from rl import keys
from rl.cli import compose
from rl.critics import load as load_critic
from rl.critics.fit import train_critic_from_config
from rl.data.collection import collect
from rl.envs.env import make_env
from rl.policies.scripted import make_scripted
from rerank.policy import RerankedPolicy

EPISODES, EPOCHS, EVAL_STARTS = (int(a) for a in sys.argv[1:4]) if len(sys.argv) > 3 else (600, 20, 32)
TASK, DATA, RUN = "lift_cube", "data/quickstart", "runs/quickstart_mc"


class MyPolicy:
    """Your base policy: anything with ``chunk_len``, ``action_dim``, ``reset(batch_size)`` and
    ``sample(obs, n) -> [B, n, chunk_len, 16]`` (camera-frame pose targets of both tools; a VLA,
    a diffusion policy). Here it hands the call to the noisy scripted expert that collected the data."""

    chunk_len, action_dim = 16, 16

    def __init__(self) -> None:
        self.expert = make_scripted(TASK, noise=1.0)

    def reset(self, batch_size: int) -> None:
        self.expert.reset(batch_size)

    def sample(self, obs, n: int) -> torch.Tensor:  # obs: TensorDict with ("observation", "state"|"pose"|"joints")
        return self.expert.sample(obs, n)


# 1. rewarded episodes of the base policy on seen variants, written as a dataset folder
collect(compose("collect", [f"task={TASK}", "policy=scripted", f"episodes={EPISODES}", f"out={DATA}", "progress=false"]))
# 2. a Monte Carlo return critic, validated on held-out whole episodes
train_critic_from_config(
    compose(
        "train_critic",
        ["critic=mc", f"dataset={DATA}", f"out={RUN}", f"critic.epochs={EPOCHS}", "within_state.states=0", "progress=false"],
    )
)
critic = load_critic(f"{RUN}/critic.pt")

# 3. the reranked policy: 16 candidates per decision; the default selector (safe) executes the
#    critic's pick only where it is confidently better than the base's own draw
base = MyPolicy()
reranked = RerankedPolicy(base, critic, n=16)


# 4. a loop of episodes: every 8 steps the policy proposes a 16-step chunk; each step's pose target
#    goes through differential IK to joint commands; finished rows are held until all are done
def success_rate(policy, starts: int) -> float:
    env = make_env(TASK, num_envs=starts, variant_set="unseen")
    td = env.reset(TensorDict({keys.RESET_SEED: torch.arange(starts)}, [starts]))  # start i from seed i, for both arms
    policy.reset(starts)
    done = torch.zeros(starts, 1, dtype=torch.bool)
    success = torch.zeros(starts, 1, dtype=torch.bool)
    t = 0
    while not done.all():
        if t % 8 == 0:
            td[keys.NOISE_SEED] = torch.arange(starts) * 1_000 + t  # each row's random draws, reproducible
            chunks = policy.sample(td, 1)[:, 0]  # [B, 16, 16]
        td[keys.POSE_ACTION] = chunks[:, t % 8]
        td[keys.STEP_MASK] = ~done
        td = env.step(td)
        success |= td[keys.SUCCESS_NEXT] & ~done
        done |= td[keys.DONE]
        td = td["next"]
        t += 1
    return success.float().mean().item()


print(
    f"base success {success_rate(base, EVAL_STARTS):.2f}, "
    f"reranked-of-16 success {success_rate(reranked, EVAL_STARTS):.2f} on {EVAL_STARTS} unseen starts"
)
