"""Per-row noise: a row's draws depend on its own noise seed, not on the rows beside it."""

import torch

from rl import keys
from rl.envs.env import make_env
from rl.policies.noise import RowNoise
from rl.policies.scripted import make_scripted


def _obs(task, b, seeds):
    obs = make_env(task, num_envs=b).reset().select(keys.OBS).copy()
    obs[keys.NOISE_SEED] = torch.tensor(seeds)
    return obs


def test_row_noise_streams_depend_on_their_seed_alone():
    a = RowNoise(3, [5, 6, 7])
    first, second = a.randn(4), a.rand(2)
    b = RowNoise(2, [7, 5])
    assert torch.equal(b.randn(4)[0], first[2]) and torch.equal(b.rand(2)[1], second[0])
    assert not torch.equal(first[0], first[1])
    fallback = RowNoise(3, None, torch.Generator().manual_seed(0))
    assert not fallback.per_row and fallback.randn(4).shape == (3, 4)


def test_scripted_rows_are_the_same_alone_or_in_any_batch():
    for task in ("lift_cube", "fold_towel"):
        obs = _obs(task, 4, [10, 11, 12, 13])
        policy = make_scripted(task, noise=1.0, seed=0)
        whole = policy.sample(obs, 5)
        for i in range(4):
            assert torch.equal(policy.sample(obs[i : i + 1], 5)[0], whole[i]), (task, i)
        assert torch.equal(policy.sample(obs[[3, 1]], 5), whole[[3, 1]])
        other = make_scripted(task, noise=1.0, seed=99)  # the policy's own seed only serves rows without one
        assert torch.equal(other.sample(obs, 5), whole)
        plain = obs.exclude(keys.NOISE_SEED)
        assert not torch.equal(other.sample(plain, 5), policy.sample(plain, 5))
