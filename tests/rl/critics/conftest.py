"""Shared trained critics of the critic tests, on the synthetic decisions of tests/rl/synthetic_decisions.py."""

from __future__ import annotations

import pytest
from tensordict import TensorDict

from tests.rl.synthetic_decisions import GAMMA, make_decisions, split_by_episode  # noqa: F401  (GAMMA: the tests' discount)

MC_TEST_CONFIG = dict(
    name="mc",
    hidden_sizes=[64, 64],
    lr=3e-3,
    batch_size=128,
    epochs=40,
    ensemble_size=5,
    seed=0,
    device="cpu",
)


@pytest.fixture(scope="package")
def smooth_split() -> tuple[TensorDict, TensorDict]:
    return split_by_episode(make_decisions(600, returns="smooth", seed=1))


@pytest.fixture(scope="package")
def rollout_split() -> tuple[TensorDict, TensorDict]:
    return split_by_episode(make_decisions(400, returns="rollout", seed=2))


@pytest.fixture(scope="package")
def mc_mse_run(smooth_split):
    from rl.critics import MCConfig, train_critic

    train, val = smooth_split
    return train_critic(MCConfig(**MC_TEST_CONFIG, loss="mse"), train, val, progress=False, task="synthetic_reach")


@pytest.fixture(scope="package")
def mc_hl_run(smooth_split):
    from rl.critics import MCConfig, train_critic

    train, val = smooth_split
    return train_critic(MCConfig(**MC_TEST_CONFIG, loss="hl_gauss"), train, val, progress=False, task="synthetic_reach")


@pytest.fixture(scope="package")
def latent_run(rollout_split):
    from rl.critics import CQLLatentConfig, train_critic

    train, val = rollout_split
    cfg = CQLLatentConfig(
        hidden_sizes=[128, 128],
        vae_hidden_sizes=[128, 128],
        lr=1e-3,
        vae_lr=2e-3,
        batch_size=256,
        vae_epochs=5,
        epochs=30,
        gamma=GAMMA,
        chunk_frame="relative",
        device="cpu",
        seed=0,
        tau=0.05,  # 0.005 in production; 210 steps here would leave the target nets near their init
    )
    return train_critic(cfg, train, val, progress=False, task="synthetic_reach")
