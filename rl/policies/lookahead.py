"""A closed-loop, one-step controller made into a chunk policy by running it ahead in a private simulator.

Meta-World's scripted experts (and any feedback controller) choose each action from the observation
the previous action led to, so they have no chunk of their own. :class:`LookaheadChunkPolicy`
writes one: from the deciding slot's saved simulator state (the ``"sim_state"`` the rollout runner
adds to the observation for a policy with ``reads_sim_state``) it restores a private one-slot env
and runs the controller ``chunk_len`` steps there, with noise added to every action,

.. math::

    a_t = \\operatorname{clip}\\big(\\pi(o_t) + \\sigma\\,\\epsilon_{\\lfloor t / h \\rfloor h}\\big), \\qquad
    o_{t+1} = f(s_t, a_t), \\quad \\epsilon \\sim \\mathcal{N}(0, I),

where ``h = noise_hold`` holds each draw for ``h`` steps (1: per step; ``chunk_len``: one draw per
chunk). The physics is deterministic, so the chunk executed open loop from the same state replays
the private run exactly: the chunk is what the noisy controller would have done, and what a
critic scores and a reranker picks among. The price: ``n * chunk_len`` private steps per decision.
The private run stops at the task's episode end (Meta-World's 500 steps); later actions repeat the
last one and are never executed.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from tensordict import TensorDictBase

from rl import keys
from rl.policies.base import noise_free_sample, require_observation
from rl.policies.noise import RowNoise, row_seeds


class LookaheadChunkPolicy:
    """``actor(obs [S]) -> action [A]`` run ahead ``chunk_len`` steps on a private env of ``task``.

    Args:
        task: a gym-family task with simulator state (``"metaworld:assembly-v3"``, ``"gym:Reacher-v5"``).
        actor: the one-step controller on numpy observations.
        chunk_len: ``T``, the chunk's length.
        noise: ``sigma``, the std of the Gaussian added to each action (in the action Box's units).
        noise_hold: ``h``, the steps each noise draw is held for (1 .. ``chunk_len``).
    """

    reads_sim_state = True

    def __init__(
        self,
        task: str,
        actor: Callable[[np.ndarray], np.ndarray],
        chunk_len: int = 8,
        noise: float = 0.0,
        noise_hold: int = 1,
        seed: int = 0,
    ) -> None:
        from rl.envs.env import make_env

        if chunk_len < 1:
            raise ValueError(f"chunk_len must be >= 1, got {chunk_len}")
        if noise < 0 or not np.isfinite(noise):
            raise ValueError(f"noise must be a finite std >= 0, got {noise}")
        if not 1 <= int(noise_hold) <= int(chunk_len):
            raise ValueError(f"noise_hold must be 1-{chunk_len} (steps a noise draw is held), got {noise_hold}")
        self.task = str(task)
        self.actor = actor
        self.chunk_len, self.noise, self.noise_hold = int(chunk_len), float(noise), int(noise_hold)
        self.generator = torch.Generator().manual_seed(int(seed))
        self.env = make_env(self.task, num_envs=1)  # the private simulator, stepped below its TimeLimit (module doc)
        if not self.env.supports_sim_state:
            raise ValueError(f"{self.task} has no simulator state: a lookahead chunk policy needs one (a MuJoCo task)")
        self.action_dim = self.env.task.action_dim
        self._low = self.env.task.action_space.low.astype(np.float64).reshape(-1)
        self._high = self.env.task.action_space.high.astype(np.float64).reshape(-1)
        self._sim = self.env._mujoco_slot(0).sim  # the unwrapped env: stepped without torchrl in the private run

    def reset(self, batch_size: int) -> None:  # stateless between decisions
        pass

    def seed(self, seed: int) -> None:
        self.generator.manual_seed(int(seed))

    def mode(self, obs: TensorDictBase) -> torch.Tensor:
        """The noise-free chunk: ``[B, 1, T, A]``."""
        return noise_free_sample(self, obs)

    def sample(self, obs: TensorDictBase, n: int) -> torch.Tensor:
        """``n`` chunks per row, ``[B, n, T, A]``, each from the row's saved state (see the module doc)."""
        require_observation(obs, "LookaheadChunkPolicy.sample")
        if not isinstance(n, int) or n < 1:
            raise ValueError(f"n must be a positive integer, got {n!r}")
        if keys.SIM_STATE not in obs.keys():
            raise ValueError(
                f"LookaheadChunkPolicy needs {keys.SIM_STATE!r} in the observation (the slot's "
                "get_state(); the rollout runner adds it for a policy with reads_sim_state)"
            )
        states = obs.get(keys.SIM_STATE).to(torch.float64).cpu().numpy()
        b, t_len, h = states.shape[0], self.chunk_len, self.noise_hold
        draws = RowNoise(b, row_seeds(obs), self.generator).randn(n, -(-t_len // h), self.action_dim).numpy()
        eps = np.repeat(draws, h, axis=2)[:, :, :t_len].astype(np.float64)  # [B, n, T, A], each draw held h steps
        out = np.empty((b, n, t_len, self.action_dim), dtype=np.float32)
        for i in range(b):
            for j in range(n):
                out[i, j] = self._run(states[i], eps[i, j])
        return torch.from_numpy(out).to(obs.device)

    def _run(self, state: np.ndarray, eps: np.ndarray) -> np.ndarray:
        """One chunk: restore ``state`` privately and run the noisy controller ``T`` steps."""
        self.env.set_state(0, state)
        sim = self._sim
        o = self.env._obs[0].numpy().astype(np.float64)
        chunk = np.empty((self.chunk_len, self.action_dim), dtype=np.float64)
        limit = getattr(sim, "max_path_length", None)
        for t in range(self.chunk_len):
            a = np.asarray(self.actor(o), dtype=np.float64).reshape(-1)
            # float32, as the chunk is stored and the env receives it: the private run is then the executed one
            a = np.clip(a + self.noise * eps[t], self._low, self._high).astype(np.float32)
            chunk[t] = a
            if t + 1 == self.chunk_len or (limit is not None and sim.curr_path_length >= limit):
                chunk[t + 1 :] = a  # past the episode's end: never executed
                break
            o = np.asarray(sim.step(a)[0], dtype=np.float64)
        return chunk.astype(np.float32)

    def __repr__(self) -> str:
        return (
            f"LookaheadChunkPolicy({self.task!r}, chunk_len={self.chunk_len}, noise={self.noise}, noise_hold={self.noise_hold})"
        )


def metaworld_expert(
    task_id: str | None = None, noise: float = 0.3, chunk_len: int = 8, noise_hold: int = 1, seed: int = 0
) -> LookaheadChunkPolicy:
    """Meta-World's scripted expert of ``task_id`` as a chunk policy (``policy=scripted`` on ``task=metaworld``)."""
    from rl.envs import metaworld

    if task_id is None:
        raise ValueError("the Meta-World expert needs the task: task=metaworld task.id=assembly-v3")
    expert = metaworld.expert(task_id)
    return LookaheadChunkPolicy(
        f"metaworld:{task_id}", expert.get_action, chunk_len=chunk_len, noise=noise, noise_hold=noise_hold, seed=seed
    )
