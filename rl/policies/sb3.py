"""Stable-Baselines3 agents as chunk policies of length one.

An SB3 agent acts one step at a time, so here a "chunk" is a single action: ``chunk_len = 1``
and ``action_dim = A`` (the flattened Box action shape). ``sample(obs, n)`` returns
``[B, n, 1, A]``: ``n`` independent draws from the agent's own action distribution, in the
environment's action units. All ``B * n`` draws come from one batched network call on the
observation repeated ``n`` times per row.

How each algorithm draws, with ``a`` the action in the env's Box ``[low, high]`` and
``u(y) = low + (y + 1)(high - low) / 2`` the map from ``[-1, 1]``:

* **PPO / A2C** (``ActorCriticPolicy``): ``a = clip(y, low, high)``, ``y ~ pi(. | s)`` from
  ``policy.get_distribution(s)`` (a diagonal Gaussian for Box actions). SB3 clips the same way
  in ``predict``; the clipped draw is *not* Gaussian where mass falls outside the Box. (With
  gSDE and ``squash_output=True`` the draw is in ``[-1, 1]`` and mapped by ``u`` instead.)
* **SAC**: ``a = u(tanh(g))``, ``g ~ N(mu(s), sigma(s))`` from
  ``policy.actor.get_action_dist_params`` and ``policy.actor.action_dist`` (a squashed
  diagonal Gaussian).
* **TD3** (deterministic actor ``mu(s) in [-1, 1]``): ``a = u(clip(mu(s) + sigma eps, -1, 1))``,
  ``eps ~ N(0, I)``, with ``sigma = td3_noise_std`` in the ``[-1, 1]`` scale (SB3 adds its
  action noise in the same scale). DDPG checkpoints load as TD3.

Observation: the tensor at ``"observation"`` when that key holds a tensor (a plain gymnasium
environment wrapped by torchrl), else ``("observation", "state")`` (the robot tasks). It must be
``[B, *observation_space.shape]`` and already in the units the agent was trained on (apply any
``VecNormalize`` statistics before calling).

Noise: per observation row from its ``"noise_seed"`` when the observation has one (what the
rollout runner passes, :mod:`rl.policies.noise`), else from the adapter's own generator
(:meth:`SB3ChunkPolicy.seed`), never torch's global one, so two workers seeded differently
draw different noise. The Gaussian draws are written out as ``mean + std * eps`` (``eps`` from
those generators) rather than through SB3's ``distribution.sample()``, which reads the global
generator; with gSDE the distribution's own sampler runs under a seed taken from the adapter's
generator.
"""

from __future__ import annotations

import contextlib
import json
import os
import zipfile
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from tensordict import TensorDictBase

from rl.keys import OBS, STATE
from rl.policies.base import require_observation
from rl.policies.noise import RowNoise, row_seeds

ALGOS = ("ppo", "a2c", "sac", "td3")


def _algo_classes() -> dict[str, type]:
    from stable_baselines3 import A2C, PPO, SAC, TD3

    return {"ppo": PPO, "a2c": A2C, "sac": SAC, "td3": TD3}


def _policy_kind(policy: Any) -> str:
    """``"actor_critic"`` | ``"sac"`` | ``"td3"`` from the SB3 policy object's type."""
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.sac.policies import SACPolicy
    from stable_baselines3.td3.policies import TD3Policy

    if isinstance(policy, ActorCriticPolicy):
        return "actor_critic"
    if isinstance(policy, SACPolicy):
        return "sac"
    if isinstance(policy, TD3Policy):
        return "td3"
    raise TypeError(
        f"unsupported SB3 policy type {type(policy).__name__}; SB3ChunkPolicy wraps PPO/A2C (ActorCriticPolicy), "
        "SAC (SACPolicy) and TD3/DDPG (TD3Policy)"
    )


def detect_algo(zip_path: str | os.PathLike[str]) -> str:
    """Which of :data:`ALGOS` saved ``zip_path``, read from the zip's ``data`` JSON (no unpickling).

    The policy class's module tells SAC (``stable_baselines3.sac``) and TD3/DDPG
    (``stable_baselines3.td3``) apart from the actor-critic family; within that family PPO is
    the one whose data has ``clip_range``.
    """
    path = os.fspath(zip_path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"SB3 model {path!r} does not exist")
    try:
        with zipfile.ZipFile(path) as z:
            data = json.loads(z.read("data"))
    except (zipfile.BadZipFile, KeyError, json.JSONDecodeError) as e:
        raise ValueError(f"{path!r} is not an SB3 model zip (need a zip with a 'data' JSON entry): {e}") from e
    module = str(data.get("policy_class", {}).get("__module__", ""))
    if module.startswith("stable_baselines3.sac"):
        return "sac"
    if module.startswith("stable_baselines3.td3"):
        return "td3"
    if module == "stable_baselines3.common.policies":
        return "ppo" if "clip_range" in data else "a2c"
    raise ValueError(f"cannot tell the algorithm of {path!r} (policy class module {module!r}); pass algo= one of {ALGOS}")


class SB3ChunkPolicy:
    """A :class:`~rl.policies.base.ChunkPolicy` around an SB3 ``BaseAlgorithm`` (see module doc).

    Args:
        model: a PPO, A2C, SAC, TD3 (or DDPG) model with a Box action space.
        env_action_space: the Box that actions are mapped or clipped to; defaults to the
            model's ``action_space`` and must have the same shape.
        td3_noise_std: exploration std for TD3's deterministic actor, in the ``[-1, 1]`` scale.
    """

    chunk_len: int = 1

    def __init__(
        self, model: Any, env_action_space: spaces.Box | None = None, *, td3_noise_std: float = 0.1, seed: int = 0
    ) -> None:
        self.model = model
        self.generator = torch.Generator().manual_seed(int(seed))
        self.policy = model.policy
        self.kind = _policy_kind(self.policy)
        space = model.action_space if env_action_space is None else env_action_space
        if not isinstance(space, spaces.Box):
            raise TypeError(f"SB3ChunkPolicy needs a Box action space, got {space}")
        if tuple(space.shape) != tuple(model.action_space.shape):
            raise ValueError(
                f"env_action_space shape {tuple(space.shape)} differs from the model's action shape "
                f"{tuple(model.action_space.shape)}"
            )
        if not (np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))):
            raise ValueError(f"SB3ChunkPolicy needs a bounded action Box, got low={space.low}, high={space.high}")
        if td3_noise_std < 0:
            raise ValueError(f"td3_noise_std must be >= 0, got {td3_noise_std}")
        obs_space = model.observation_space
        if not isinstance(obs_space, spaces.Box):
            raise TypeError(f"SB3ChunkPolicy reads one observation tensor (a Box space), got {obs_space}")
        self.action_space = space
        self.obs_shape = tuple(obs_space.shape)
        self.action_dim = int(np.prod(space.shape))
        self.td3_noise_std = float(td3_noise_std)
        self.algo = type(model).__name__.lower()
        device = self.policy.device
        self._low = torch.as_tensor(space.low, dtype=torch.float32, device=device).reshape(-1)
        self._high = torch.as_tensor(space.high, dtype=torch.float32, device=device).reshape(-1)

    @classmethod
    def load(
        cls,
        zip_path: str | os.PathLike[str],
        algo: str | None = None,
        *,
        env_action_space: spaces.Box | None = None,
        td3_noise_std: float = 0.1,
        device: str = "cpu",
    ) -> "SB3ChunkPolicy":
        """Load an SB3 ``.zip``; ``algo`` (one of :data:`ALGOS`) is detected when ``None``."""
        algo = detect_algo(zip_path) if algo is None else algo.lower()
        classes = _algo_classes()
        if algo not in classes:
            raise ValueError(f"unknown SB3 algo {algo!r}; valid: {ALGOS}")
        model = classes[algo].load(os.fspath(zip_path), device=device)
        return cls(model, env_action_space, td3_noise_std=td3_noise_std)

    def reset(self, batch_size: int) -> None:
        """Stateless (feed-forward SB3 policies): nothing to forget."""

    def seed(self, seed: int) -> None:
        """Seed the generator used when an observation carries no ``"noise_seed"``."""
        self.generator.manual_seed(int(seed))

    def read_obs(self, obs: TensorDictBase) -> tuple[torch.Tensor, torch.device]:
        """Validated observation ``[B, *obs_shape]`` on the model's device, and its own device."""
        require_observation(obs, "SB3ChunkPolicy.sample")
        keys = obs.keys(include_nested=True)
        if OBS in keys and isinstance(obs.get(OBS), torch.Tensor):
            x, where = obs.get(OBS), OBS
        elif STATE in keys:
            x, where = obs.get(STATE), STATE
        else:
            raise ValueError(f"observation has neither a tensor at {OBS!r} nor {STATE}")
        if tuple(x.shape[1:]) != self.obs_shape or x.ndim != len(self.obs_shape) + 1:
            raise ValueError(
                f"{where!r} has shape {tuple(x.shape)}, expected [B, {', '.join(map(str, self.obs_shape))}] "
                f"(the model's observation space)"
            )
        if not torch.isfinite(x).all():
            raise ValueError(f"{where!r} holds NaN or inf")
        return x.to(self.policy.device, torch.float32), x.device

    def _unscale(self, y: torch.Tensor) -> torch.Tensor:
        return self._low + 0.5 * (y + 1.0) * (self._high - self._low)

    def sample(self, obs: TensorDictBase, n: int) -> torch.Tensor:
        """``n`` action draws per row: ``[B, n, 1, A]`` float32 on the observation's device."""
        if not isinstance(n, int) or n < 1:
            raise ValueError(f"n must be a positive integer, got {n!r}")
        x, out_device = self.read_obs(obs)
        b = x.shape[0]
        x = x.repeat_interleave(n, dim=0)
        policy = self.policy
        policy.set_training_mode(False)
        noise = RowNoise(b, row_seeds(obs), self.generator)
        eps = lambda: noise.randn(n, self.action_dim).reshape(b * n, -1).to(x.device)  # noqa: E731
        with torch.no_grad():
            if self.kind == "actor_critic":
                if policy.use_sde:
                    with self._seeded_global_rng():
                        policy.reset_noise(b * n)
                        a = policy.get_distribution(x).sample().reshape(b * n, -1)
                else:  # a diagonal Gaussian: mean + std * eps
                    normal = policy.get_distribution(x).distribution
                    a = (normal.mean + normal.stddev * eps()).reshape(b * n, -1)
                if policy.squash_output:
                    a = self._unscale(a)
                else:
                    a = torch.maximum(torch.minimum(a, self._high), self._low)
            elif self.kind == "sac":
                actor = policy.actor
                mean, log_std, kwargs = actor.get_action_dist_params(x)
                if actor.use_sde:
                    with self._seeded_global_rng():
                        actor.reset_noise(b * n)
                        a = actor.action_dist.proba_distribution(mean, log_std, **kwargs).sample()
                else:  # a squashed diagonal Gaussian: tanh(mean + std * eps)
                    a = torch.tanh(mean + log_std.exp() * eps())
                a = self._unscale(a.reshape(b * n, -1))
            else:
                mu = policy.actor(x).reshape(b * n, -1)
                a = (mu + self.td3_noise_std * eps()).clamp(-1.0, 1.0)
                a = self._unscale(a)
        return a.reshape(b, n, 1, self.action_dim).float().to(out_device)

    def mode(self, obs: TensorDictBase) -> torch.Tensor:
        """The agent's deterministic action (SB3's ``predict(deterministic=True)``): ``[B, 1, 1, A]``.

        PPO / A2C: the Gaussian's mean, clipped (or mapped by ``u`` when squashed); SAC:
        ``u(tanh(mu))``; TD3: ``u(mu)``."""
        x, out_device = self.read_obs(obs)
        policy = self.policy
        policy.set_training_mode(False)
        with torch.no_grad():
            if self.kind == "actor_critic":
                a = policy.get_distribution(x).mode().reshape(x.shape[0], -1)
                a = self._unscale(a) if policy.squash_output else torch.maximum(torch.minimum(a, self._high), self._low)
            elif self.kind == "sac":
                mean, _, _ = policy.actor.get_action_dist_params(x)
                a = self._unscale(torch.tanh(mean).reshape(x.shape[0], -1))
            else:
                a = self._unscale(policy.actor(x).reshape(x.shape[0], -1).clamp(-1.0, 1.0))
        return a.reshape(x.shape[0], 1, 1, self.action_dim).float().to(out_device)

    def scale(self, action: torch.Tensor) -> torch.Tensor:
        """Env-unit actions to the agent's ``[-1, 1]`` scale (what its Q networks take): the inverse of ``u``."""
        low, high = self._low.to(action.device), self._high.to(action.device)
        return 2.0 * (action - low) / (high - low) - 1.0

    @contextlib.contextmanager
    def _seeded_global_rng(self):
        """A block in which torch's global generator is seeded from the adapter's (gSDE's sampler reads it)."""
        seed = int(torch.randint(0, 2**62, (1,), generator=self.generator))
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            yield

    def __repr__(self) -> str:
        return f"SB3ChunkPolicy(algo={self.algo!r}, action_dim={self.action_dim}, obs_shape={self.obs_shape})"
