"""An episode's decision rows from its step rows: one definition for the collector
(:class:`rl.data.rollout.RolloutRunner`) and the dataset importers (:mod:`rl.data.formats.rebuild`)."""

from __future__ import annotations

from collections.abc import Mapping

import torch
from tensordict import TensorDict

from rl import keys
from rl.data.returns import discounted_window_sums


def decision_rows(
    obs: TensorDict,
    next_obs: TensorDict,
    rewards: torch.Tensor,
    terminated: torch.Tensor,
    return_to_go: torch.Tensor,
    ts: list[int],
    chunks: torch.Tensor,
    *,
    success: bool,
    episode: int,
    variant: int,
    gamma: float,
    extras: Mapping[str, torch.Tensor | TensorDict] | None = None,
) -> TensorDict:
    """The decision rows of one episode of ``n`` steps, one tensor per key.

    ``obs`` / ``next_obs``: the step rows' observations and next observations ``[n]``; ``rewards``,
    ``terminated``, ``return_to_go``: ``[n]``; ``ts``: the decision steps (ascending, ``ts[0] = 0``);
    ``chunks``: ``[len(ts), T, D]``; ``extras``: further per-decision columns (``sim_state``, ``info``).
    A decision executes its steps up to the next decision (the last one: to the episode's end); its
    observation is the step row at its ``t`` (the step recorded the very observation the policy
    saw), its ``next_obs`` the next-observation row of its last executed step. The collector and
    the dataset importers (:mod:`rl.data.formats`) both build decision rows here, so an imported
    dataset's rows are computed exactly as a collected one's.
    """
    n = int(rewards.shape[0])
    nd = len(ts)
    ends = list(ts[1:]) + [n]
    t_idx = torch.tensor(ts, dtype=torch.int64)
    last_idx = torch.tensor(ends, dtype=torch.int64) - 1
    term_count = torch.cumsum(terminated.to(torch.int64), 0)
    before = torch.where(t_idx > 0, term_count[(t_idx - 1).clamp_min(0)], torch.zeros_like(t_idx))
    row = {
        keys.OBS: TensorDict({k: v[t_idx] for k, v in obs.items()}, batch_size=[nd]),
        keys.CHUNK: chunks,
        keys.EXEC_LEN: torch.tensor([e - t for t, e in zip(ts, ends)], dtype=torch.int64),
        keys.RETURN_TO_GO: return_to_go[t_idx],
        keys.REWARD_K: torch.tensor(discounted_window_sums(rewards, ts, ends, gamma), dtype=torch.float32),
        keys.NEXT_OBS: TensorDict({k: v[last_idx] for k, v in next_obs.items()}, batch_size=[nd]),
        keys.DONE_K: (term_count[last_idx] - before) > 0,
        keys.SUCCESS: torch.full((nd,), success, dtype=torch.bool),
        keys.EPISODE: torch.full((nd,), episode, dtype=torch.int64),
        keys.DECISION_T: t_idx,
        keys.VARIANT: torch.full((nd,), variant, dtype=torch.int64),
    }
    row.update(extras or {})
    return TensorDict(row, batch_size=[nd])
