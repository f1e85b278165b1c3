"""A one-step controller as a chunk policy on a gymnasium MuJoCo env: its chunk replays its private run."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from rl import keys
from rl.data.rollout import EpisodeSpec, RolloutRunner
from rl.envs.env import make_env
from rl.policies.lookahead import LookaheadChunkPolicy


def _pd(obs: np.ndarray) -> np.ndarray:
    """A feedback controller on Reacher's observation: push the fingertip toward the target."""
    return np.clip(-5.0 * obs[8:10], -1.0, 1.0)


def test_a_feedback_controller_becomes_a_chunk_policy_whose_chunks_replay_exactly():
    policy = LookaheadChunkPolicy("gym:Reacher-v5", _pd, chunk_len=6, noise=0.2, noise_hold=3, seed=0)
    env = make_env("gym:Reacher-v5", num_envs=1)
    td = env.reset(
        TensorDict(
            {
                keys.RESET: torch.ones(1, 1, dtype=torch.bool),
                keys.RESET_SEED: torch.tensor([3]),
                keys.RESET_VARIANT: torch.tensor([0]),
            },
            batch_size=[1],
        )
    )
    obs = td.select(keys.OBS).copy()
    obs.set(keys.SIM_STATE, torch.as_tensor(env.get_state(0))[None])
    chunk = policy.sample(obs, 2)
    assert chunk.shape == (1, 2, 6, 2) and not torch.equal(chunk[0, 0], chunk[0, 1])
    # executed open loop from the same state, the chunk retraces the private run observation for observation
    policy.env.set_state(0, env.get_state(0))
    private, o = [], policy.env._obs[0].numpy().astype(np.float64)
    for t in range(6):
        private.append(o)
        o = policy._sim.step(chunk[0, 0, t].numpy())[0]
    for t in range(6):
        np.testing.assert_array_equal(td[keys.STATE][0].numpy(), private[t].astype(np.float32))
        td = env.step(TensorDict({"action": chunk[:, 0, t]}, batch_size=[1]))["next"]
    # through the runner: the noise-free controller's chunks, replanned every 3 steps, run whole episodes
    free = LookaheadChunkPolicy("gym:Reacher-v5", _pd, chunk_len=6)
    records = []
    RolloutRunner(make_env("gym:Reacher-v5", num_envs=2), free, replan_every=3).run(
        [EpisodeSpec(e, 0, 10 + e) for e in range(2)], records.append
    )
    assert [r.steps.shape[0] for r in records] == [50, 50] and all(r.decisions.shape[0] == 17 for r in records)


def test_bad_settings_and_envs_without_state_are_refused():
    with pytest.raises(ValueError, match="noise_hold"):
        LookaheadChunkPolicy("gym:Reacher-v5", _pd, chunk_len=4, noise_hold=5)
    with pytest.raises(ValueError, match="noise must be"):
        LookaheadChunkPolicy("gym:Reacher-v5", _pd, noise=-1.0)
    with pytest.raises(ValueError, match="no simulator state"):
        LookaheadChunkPolicy("gym:Pendulum-v1", lambda o: np.zeros(1))
    with pytest.raises(ValueError, match="plans from the simulator state"):
        RolloutRunner(make_env("gym:Pendulum-v1"), _StatePlanner(), replan_every=1)


class _StatePlanner:
    reads_sim_state, chunk_len, action_dim = True, 1, 1

    def reset(self, batch_size: int) -> None:
        pass
