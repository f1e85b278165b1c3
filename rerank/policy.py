"""``RerankedPolicy``: sample N chunks, score them with a critic, execute the selected one.

It is itself a :class:`~rl.policies.base.ChunkPolicy` (so it can be collected, evaluated and
nested like any other) and a TensorDict module (``forward`` writes ``"chunk"`` and the first
step as ``keys.POSE_ACTION``), and offers an SB3-style ``predict`` for gymnasium users.

Candidates share their randomness across calls (common random numbers): when the observation
carries per-row ``"noise_seed"`` ``s`` (every rollout does), candidate ``j`` is the base's draw
from seed ``s`` for ``j = 0``, the very draw the base itself would execute from that observation,
and from ``mix(s, 1, j)`` for ``j >= 1``. So reranked-of-4's candidates are the first 4 of
reranked-of-16's, and candidate 0 is the base's own choice, which the ``safe`` selector falls back
to (:mod:`rerank.select`).

Safety: observations with NaN or the wrong layout raise; a base that returns the wrong shape,
dtype or non-finite chunks raises, naming what was expected; non-finite critic scores fall back to
the base policy's first sample for that row (counted in ``fallback_count``), so garbage scores
never choose what the robot executes.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase

from rl import keys
from rl.critics.within_state import trusted
from rl.policies.base import all_finite, require_observation
from rl.policies.loading import as_chunk_policy
from rl.policies.noise import RowNoise, derive, row_seeds, with_row_seeds
from rl.seeding import mix
from rerank.sampler import CandidateSampler
from rerank.select import ArgmaxSelector, SafeSelector, make_selector


class RerankedPolicy(TensorDictModuleBase):
    # what forward reads (pose and joints where the base policy or the critic uses them; the noise
    # seed where the caller gives one) and writes
    in_keys = [keys.STATE, keys.POSE, keys.JOINTS, keys.NOISE_SEED]
    out_keys = [keys.CHUNK, keys.POSE_ACTION]

    def __init__(
        self,
        base,
        critic,
        n: int = 16,
        selector=None,
        proposal: str = "base",
        seed: int = 0,
        include_mode: bool = False,
        record_candidates: bool = False,
    ):
        super().__init__()
        if n < 1:
            raise ValueError(f"n (candidates per decision) must be >= 1, got {n}")
        base = as_chunk_policy(base)  # a Stable-Baselines3 model is wrapped as an SB3ChunkPolicy
        if include_mode and not callable(getattr(base, "mode", None)):
            raise ValueError(f"include_mode=True needs a base with mode(obs); {type(base).__name__} has none")
        self.base, self.critic, self.n = base, critic, int(n)
        #: the base's deterministic chunk joins the n samples as candidate 0 (n + 1 in all)
        self.include_mode = bool(include_mode)
        #: put every candidate chunk ``[N, T, D]`` into ``last_decision_info["candidates"]`` (for
        #: episode videos, which draw them; off by default: it is N chunks per decision row)
        self.record_candidates = bool(record_candidates)
        self.selector = selector if selector is not None else SafeSelector()
        self.sampler = CandidateSampler(base, critic, proposal)
        self.chunk_len = base.chunk_len
        self.action_dim = base.action_dim
        self.reads_sim_state = bool(getattr(base, "reads_sim_state", False))  # the runner then adds "sim_state"
        self.generator = torch.Generator().manual_seed(seed)
        self.fallback_count = 0
        self.last_decision_info: TensorDict | None = None
        self.state_dim = getattr(critic, "state_dim", None)
        #: False for a critic its own within-state estimate showed no better than random: a gated
        #: safe selector then executes candidate 0 (the base's draw) everywhere (rerank.select)
        self.critic_trusted = trusted(critic)

    # ------------------------------------------------------------------ ChunkPolicy
    def reset(self, batch_size: int) -> None:
        self.base.reset(batch_size)

    def seed(self, seed: int) -> None:
        self.generator.manual_seed(seed)
        if hasattr(self.base, "seed"):
            self.base.seed(seed + 1)

    def _validate(self, obs: TensorDictBase) -> None:
        state = require_observation(obs, "RerankedPolicy.sample").get(keys.STATE, None)
        if state is None:
            raise ValueError(f"observation must hold {keys.STATE}; got keys {list(obs.keys(True, True))}")
        if state.dim() != 2:
            raise ValueError(f"observation state must be [B, S], got {tuple(state.shape)}")
        if self.state_dim is not None and state.shape[-1] != self.state_dim:
            raise ValueError(f"observation state has {state.shape[-1]} values; the critic was trained on {self.state_dim}")
        for key in (keys.STATE, keys.POSE, keys.JOINTS):
            value = state if key == keys.STATE else obs.get(key, None)
            if value is not None and not all_finite(value):
                raise ValueError(f"observation {key} contains NaN or inf")

    @torch.inference_mode()
    def sample(self, obs: TensorDictBase, n: int = 1) -> torch.Tensor:
        """``n`` reranked chunks per observation, ``[B, n, T, D]``; each is the pick among ``self.n`` candidates."""
        self._validate(obs)
        b = obs.batch_size[0]
        flat = obs.unsqueeze(1).expand(b, n).reshape(b * n) if n > 1 else obs
        # Per-row noise (rl.policies.noise): the candidates, the critic (the random arm's scores)
        # and the selector each draw from their own sub-stream of the row's seed.
        seeds = row_seeds(obs)
        if seeds is not None and n > 1:
            seeds = [mix(s, j) for s in seeds for j in range(n)]
        cand = self._candidates(flat, seeds)  # [B*n, N, T, D]
        if self.include_mode:
            mode = self._checked(self.base.mode(flat), flat.shape[0], 1, "mode(obs)")
            cand = torch.cat([mode.to(cand), cand], dim=1)
        critic_obs = with_row_seeds(flat, derive(seeds, 3))
        members = None
        if getattr(self.selector, "uses_members", False) and callable(getattr(self.critic, "member_scores", None)):
            members = self.critic.member_scores(critic_obs, cand)  # [K, B*n, N]
            std, mean = torch.std_mean(members, 0, correction=0)  # what score() returns, from the same values
        else:
            mean, std = self.critic.score(critic_obs, cand)
        pick_noise = RowNoise(b * n, derive(seeds, 2), self.generator)
        if all_finite(mean + std):  # the usual case: every score finite (inf + -inf is NaN too)
            idx, kept = self._decide(mean, std, pick_noise, members)
            bad = None
        else:
            bad = ~(torch.isfinite(mean).all(-1) & torch.isfinite(std).all(-1))
            safe_mean = torch.where(torch.isfinite(mean), mean, torch.full_like(mean, -torch.inf))
            safe_std = torch.nan_to_num(std, nan=0.0, posinf=0.0, neginf=0.0)
            idx, kept = self._decide(safe_mean, safe_std, pick_noise, None)
            idx = torch.where(bad, torch.zeros_like(idx), idx)  # fallback: the base policy's first sample
            kept = kept & ~bad
            self.fallback_count += int(bad.sum())
        chosen = cand[torch.arange(cand.shape[0]), idx] if cand.shape[0] > 1 else cand[0, idx]
        # per-output info only when one chunk is drawn per row; the TensorDict is built on first read
        self._decision = (idx, mean, std, bad, kept, cand if self.record_candidates else None) if n == 1 else None
        return chosen.reshape(b, n, *chosen.shape[1:])

    def _decide(self, mean, std, noise, members) -> tuple[torch.Tensor, torch.Tensor]:
        """``(index, kept_base)`` of the selector (a plain callable selector never keeps the base)."""
        if not self.critic_trusted and getattr(self.selector, "gate", False):
            best = mean.argmax(-1)
            return torch.zeros_like(best), best != 0
        if isinstance(self.selector, SafeSelector):
            return self.selector.decide(mean, std, noise, members, base_is_mode=self.include_mode)
        decide = getattr(self.selector, "decide", None)
        if callable(decide):
            return decide(mean, std, noise, members)
        idx = self.selector(mean, std, noise)
        return idx, torch.zeros_like(idx, dtype=torch.bool)

    def _candidates(self, flat: TensorDictBase, seeds: list[int] | None) -> torch.Tensor:
        """``self.n`` candidates per row ``[R, N, T, D]``, candidate ``j`` from its own stream (module doc)."""
        rows = flat.shape[0]
        if seeds is None:  # no per-row seeds: one batched draw from the base's own generator
            cand = self.sampler(with_row_seeds(flat, None), self.n)
            return self._checked(cand, rows, self.n, f"sample(obs, {self.n})")
        # candidate 0 in the very call the base makes alone (same rows, same seeds), so that it equals
        # the base's draw bit for bit, not only to a neural base's float rounding across batch sizes
        first = self._checked(self.sampler(with_row_seeds(flat, seeds), 1), rows, 1, "sample(obs, 1)")
        if self.n == 1:
            return first
        expanded = flat.unsqueeze(1).expand(rows, self.n - 1).reshape(rows * (self.n - 1))
        cand_seeds = [mix(s, 1, j) for s in seeds for j in range(1, self.n)]
        rest = self._checked(self.sampler(with_row_seeds(expanded, cand_seeds), 1), rows * (self.n - 1), 1, "sample(obs, 1)")
        return torch.cat([first, rest.reshape(rows, self.n - 1, *rest.shape[2:])], dim=1)

    def _checked(self, chunks, rows: int, n: int, call: str) -> torch.Tensor:
        """The base's output if it is a finite float tensor ``[rows, n, chunk_len, action_dim]``, else a clear error."""
        want = f"a finite float tensor [{rows}, {n}, {self.chunk_len}, {self.action_dim}] ([B, n, chunk_len, action_dim])"
        who = f"base policy {type(self.base).__name__}.{call}"
        if not isinstance(chunks, torch.Tensor):
            raise TypeError(f"{who} returned {type(chunks).__name__}; expected {want}")
        if not chunks.is_floating_point():
            raise TypeError(f"{who} returned dtype {chunks.dtype}; expected {want}")
        if tuple(chunks.shape) != (rows, n, self.chunk_len, self.action_dim):
            raise ValueError(f"{who} returned shape {tuple(chunks.shape)}; expected {want}")
        if not all_finite(chunks):
            raise ValueError(f"{who} returned NaN or inf; expected {want}")
        return chunks

    @property
    def last_decision_info(self) -> TensorDict | None:
        """The last :meth:`sample`'s per-row decision (``chosen_index``, ``chosen_mean``,
        ``chosen_std``, ``candidate_mean``, ``candidate_std``, ``fallback``, ``kept_base`` (the
        ``safe`` selector executed candidate 0 although the critic preferred another), and with
        ``record_candidates`` the ``candidates`` ``[N, T, D]`` themselves), or ``None`` when it
        drew more than one chunk per row (or nothing was sampled yet)."""
        if self._decision is None:
            return None
        if not isinstance(self._decision, TensorDict):
            idx, mean, std, bad, kept, cand = self._decision
            rows = torch.arange(mean.shape[0])
            info = TensorDict(
                {
                    "chosen_index": idx,
                    "chosen_mean": mean[rows, idx],
                    "chosen_std": std[rows, idx],
                    "candidate_mean": mean,
                    "candidate_std": std,
                    "fallback": torch.zeros(mean.shape[0], dtype=torch.bool, device=mean.device) if bad is None else bad,
                    "kept_base": kept,
                },
                batch_size=[mean.shape[0]],
            )
            if cand is not None:
                info.set("candidates", cand.clone())
            self._decision = info
        return self._decision

    @last_decision_info.setter
    def last_decision_info(self, value: TensorDict | None) -> None:
        self._decision = value

    # ------------------------------------------------------------------ TensorDict module
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        chunk = self.sample(tensordict, 1)[:, 0]
        tensordict.set(keys.CHUNK, chunk)
        tensordict.set(keys.POSE_ACTION, chunk[:, 0])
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


def build_reranked(
    base: Mapping[str, Any],
    critic_path: str,
    n: int,
    selector: Mapping[str, Any] | str,
    proposal: str,
    include_mode: bool,
    record_candidates: bool,
    chunk_len: int,
    seed: int = 0,
) -> RerankedPolicy:
    """Hydra entry (``policy=reranked``, :class:`~rerank.config.RerankedPolicyConfig`'s fields,
    every one given: :func:`rl.policies.loading.build_policy` types the config first): a base policy
    config (typed by its ``name``, :func:`rl.policies.config.policy_config`) and a critic: a
    checkpoint path (a critic.pt, or an SB3 agent's .zip whose Q networks score), ``"random"``
    (random-of-N) or ``"sb3_q"`` (the SB3 base's own Q networks): a registered scorer
    (:func:`rl.critics.registry.scorer_names`). ``chunk_len`` is recorded, not used: the policy's
    chunks are its base's."""
    from rl.critics import load as load_critic
    from rl.critics.registry import make_scorer, scorer_names
    from rl.policies.config import policy_config
    from rl.policies.loading import build_policy

    base_policy = build_policy(policy_config(base), seed=seed + 7)
    if critic_path in scorer_names():  # a scorer made for this base (random, sb3_q), not a file
        critic_model = make_scorer(critic_path, base_policy, seed)
    else:
        critic_model = load_critic(critic_path)
    sel = make_selector(selector) if isinstance(selector, str) else make_selector(**dict(selector))
    return RerankedPolicy(
        base_policy,
        critic_model,
        n=n,
        selector=sel,
        proposal=proposal,
        seed=seed,
        include_mode=include_mode,
        record_candidates=record_candidates,
    )


def build_reranked_policy(cfg: Any) -> RerankedPolicy:
    """``policy=reranked``'s registered builder (:mod:`rerank.parts`): :func:`build_reranked` of a
    typed :class:`~rerank.config.RerankedPolicyConfig`'s fields (seeded afterwards by
    :func:`rl.policies.loading.build_policy`)."""
    from rl.config import plain

    fields = {k: v for k, v in plain(cfg).items() if k not in ("name", "_target_", "_recursive_")}
    return build_reranked(**fields)
