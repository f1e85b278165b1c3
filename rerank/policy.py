"""``RerankedPolicy``: sample N chunks, score them with a critic, execute the selected one.

It is itself a :class:`~rl.policies.base.ChunkPolicy` (so it can be collected, evaluated and
nested like any other) and a TensorDict module (``forward`` writes ``"chunk"`` and the first
step as ``"pose_action"``), and offers an SB3-style ``predict`` for gymnasium users.

Safety: observations with NaN or the wrong layout raise; non-finite critic scores fall back to
the base policy's first sample for that row (counted in ``fallback_count``), so garbage scores
never choose what the robot executes.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase

from rl import keys
from rerank.sampler import CandidateSampler
from rerank.select import ArgmaxSelector, make_selector


class RerankedPolicy(TensorDictModuleBase):
    in_keys = [keys.STATE]
    out_keys = [keys.CHUNK, "pose_action"]

    def __init__(self, base, critic, n: int = 16, selector=None, proposal: str = "base", seed: int = 0):
        super().__init__()
        if n < 1:
            raise ValueError(f"n (candidates per decision) must be >= 1, got {n}")
        self.base, self.critic, self.n = base, critic, int(n)
        self.selector = selector if selector is not None else ArgmaxSelector()
        self.sampler = CandidateSampler(base, critic, proposal)
        self.chunk_len = base.chunk_len
        self.action_dim = base.action_dim
        self.generator = torch.Generator().manual_seed(seed)
        self.fallback_count = 0
        self.last_decision_info: TensorDict | None = None
        self.state_dim = getattr(critic, "state_dim", None)

    # ------------------------------------------------------------------ ChunkPolicy
    def reset(self, batch_size: int) -> None:
        self.base.reset(batch_size)

    def seed(self, seed: int) -> None:
        self.generator.manual_seed(seed)
        if hasattr(self.base, "seed"):
            self.base.seed(seed + 1)

    def _validate(self, obs: TensorDictBase) -> None:
        if keys.STATE not in obs.keys(include_nested=True):
            raise ValueError(f"observation must hold {keys.STATE}; got keys {list(obs.keys(True, True))}")
        state = obs[keys.STATE]
        if state.dim() != 2:
            raise ValueError(f"observation state must be [B, S], got {tuple(state.shape)}")
        if self.state_dim is not None and state.shape[-1] != self.state_dim:
            raise ValueError(f"observation state has {state.shape[-1]} values; the critic was trained on {self.state_dim}")
        for key in (keys.STATE, keys.POSE, keys.JOINTS):
            if key in obs.keys(include_nested=True) and not torch.isfinite(obs[key]).all():
                raise ValueError(f"observation {key} contains NaN or inf")

    @torch.inference_mode()
    def sample(self, obs: TensorDictBase, n: int = 1) -> torch.Tensor:
        """``n`` reranked chunks per observation, ``[B, n, T, D]``; each is the pick among ``self.n`` candidates."""
        self._validate(obs)
        b = obs.batch_size[0]
        flat = obs.unsqueeze(1).expand(b, n).reshape(b * n) if n > 1 else obs
        cand = self.sampler(flat, self.n)  # [B*n, N, T, D]
        mean, std = self.critic.score(flat, cand)
        bad = ~(torch.isfinite(mean).all(-1) & torch.isfinite(std).all(-1))
        safe_mean = torch.where(torch.isfinite(mean), mean, torch.full_like(mean, -torch.inf))
        safe_std = torch.nan_to_num(std, nan=0.0, posinf=0.0, neginf=0.0)
        idx = self.selector(safe_mean, safe_std, self.generator)
        idx = torch.where(bad, torch.zeros_like(idx), idx)  # fallback: the base policy's first sample
        self.fallback_count += int(bad.sum())
        rows = torch.arange(cand.shape[0])
        chosen = cand[rows, idx]
        self.last_decision_info = TensorDict(
            {
                "chosen_index": idx,
                "chosen_mean": mean[rows, idx],
                "chosen_std": std[rows, idx],
                "candidate_mean": mean,
                "candidate_std": std,
                "fallback": bad,
            },
            batch_size=[cand.shape[0]],
        )
        if n > 1:
            self.last_decision_info = None  # per-output info only when one chunk is drawn per row
        return chosen.reshape(b, n, *chosen.shape[1:])

    # ------------------------------------------------------------------ TensorDict module
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        chunk = self.sample(tensordict, 1)[:, 0]
        tensordict.set(keys.CHUNK, chunk)
        tensordict.set("pose_action", chunk[:, 0])
        return tensordict

    # ------------------------------------------------------------------ gymnasium / SB3 style
    def predict(self, observation, state=None, episode_start=None, deterministic: bool = False):
        """SB3's ``predict``: ``observation`` ``[obs_dim]`` or ``[B, obs_dim]`` (numpy) to the first
        action of the selected chunk. ``deterministic`` makes softmax selection greedy."""
        obs = np.asarray(observation, dtype=np.float32)
        single = obs.ndim == 1
        s = torch.as_tensor(obs[None] if single else obs)
        td = TensorDict({keys.OBS: TensorDict({"state": s}, batch_size=[s.shape[0]])}, batch_size=[s.shape[0]])
        selector = self.selector
        if deterministic:
            self.selector = ArgmaxSelector() if getattr(selector, "name", "") == "softmax" else selector
        try:
            action = self.sample(td, 1)[:, 0, 0].numpy()
        finally:
            self.selector = selector
        return (action[0] if single else action), None


def build_reranked(base: dict, critic: str, n: int = 16, selector: dict | str = "argmax", proposal: str = "base",
                   seed: int = 0, chunk_len: int | None = None, **_ignored) -> RerankedPolicy:
    """Hydra entry: a base policy config and a critic checkpoint path (``"random"``: random-of-N)."""
    from rl.collect import build_policy
    from rl.critics import load as load_critic
    from rerank.random_critic import RandomCritic

    base_policy = build_policy(dict(base), seed=seed + 7)
    critic_model = RandomCritic(seed) if critic == "random" else load_critic(critic)
    sel = make_selector(selector) if isinstance(selector, str) else make_selector(**dict(selector))
    return RerankedPolicy(base_policy, critic_model, n=n, selector=sel, proposal=proposal, seed=seed)
