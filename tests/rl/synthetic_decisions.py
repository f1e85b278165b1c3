"""Synthetic decision-level datasets for the tests of critics and chunk features.

``make_decisions`` simulates a tiny reach task in the 16D pose contract: the left tool starts at
``p_0`` and should reach a goal ``g``; at each decision the behaviour policy samples a chunk of
``T`` pose targets moving a random fraction ``alpha`` of the way towards the goal plus noise
(good and bad chunks alike), the first ``k`` targets are executed exactly, and each executed step
earns ``r = exp(-|p - g|^2 / 0.05)``. Returns, ``reward_k``, ``next_obs``, ``done_k`` and
``success`` follow the contract of :mod:`rl.keys` exactly (``return_to_go = reward_k + gamma^k
return_to_go(next)``), so the TD critic can be trained on it.

With ``returns="smooth"`` the return-to-go is replaced by a known smooth function of the state and
the chunk (see :func:`smooth_return`), so that a perfect regressor reaches R^2 = 1.
"""

from __future__ import annotations

import math
from pathlib import Path

import torch
from tensordict import TensorDict

from rl import keys


GAMMA = 0.9


def _pose(p_left: torch.Tensor, p_right: torch.Tensor, quat: torch.Tensor, grip: torch.Tensor) -> torch.Tensor:
    return torch.cat([p_left, quat, grip[:, :1], p_right, quat, grip[:, 1:]], dim=-1)


def smooth_return(state: torch.Tensor, chunk: torch.Tensor) -> torch.Tensor:
    """``2 exp(-|c_T - g|^2 / 0.05) + 0.3 sin(4 c_T,x) + 0.5 gripper`` of the chunk's last target."""
    goal = state[:, 3:6]
    last = chunk[:, -1]
    dist2 = (last[:, :3] - goal).square().sum(-1)
    return 2.0 * torch.exp(-dist2 / 0.05) + 0.3 * torch.sin(4.0 * last[:, 0]) + 0.5 * last[:, 7]


def make_decisions(
    num_episodes: int,
    *,
    decisions: int = 6,
    chunk_len: int = 4,
    exec_len: int = 2,
    gamma: float = GAMMA,
    returns: str = "rollout",
    seed: int = 0,
) -> TensorDict:
    """Decision rows ``[num_episodes * decisions]`` of the synthetic reach task (see module docstring)."""
    g = torch.Generator().manual_seed(seed)
    e, t_len, k = num_episodes, chunk_len, exec_len

    def u(*shape: int, lo: float = -0.25, hi: float = 0.25) -> torch.Tensor:
        return lo + (hi - lo) * torch.rand(*shape, generator=g)

    goal, p_left, p_right = u(e, 3), u(e, 3), u(e, 3)
    quat = torch.nn.functional.normalize(torch.tensor([1.0, 0.0, 0.0, 0.0]) + 0.2 * torch.randn(e, 4, generator=g), dim=-1)
    grip = torch.zeros(e, 2)
    skill = torch.rand(e, 1, generator=g)  # the behaviour policy's quality in this episode
    rows: list[dict[str, torch.Tensor]] = []
    step_rewards = torch.zeros(e, decisions * k)
    for d in range(decisions):
        state = torch.cat([p_left, goal, p_right], dim=-1)
        pose = _pose(p_left, p_right, quat, grip)
        alpha = (skill + 0.15 * torch.randn(e, 1, generator=g)).clamp(0.0, 1.0)
        direction = alpha * (goal - p_left) + (1 - alpha) * 0.1 * torch.randn(e, 3, generator=g)
        frac = torch.arange(1, t_len + 1).float().view(1, t_len, 1) / t_len
        pos_left = p_left.unsqueeze(1) + direction.unsqueeze(1) * frac  # [E, T, 3]
        pos_right = (p_right + 0.01 * torch.randn(e, 3, generator=g)).unsqueeze(1).expand(e, t_len, 3)
        grip_cmd = torch.rand(e, 2, generator=g)
        chunk = torch.cat(
            [
                pos_left,
                quat.unsqueeze(1).expand(e, t_len, 4),
                grip_cmd[:, None, :1].expand(e, t_len, 1),
                pos_right,
                quat.unsqueeze(1).expand(e, t_len, 4),
                grip_cmd[:, None, 1:].expand(e, t_len, 1),
            ],
            dim=-1,
        )
        executed = pos_left[:, :k]  # [E, k, 3]
        step_rewards[:, d * k : (d + 1) * k] = torch.exp(-(executed - goal.unsqueeze(1)).square().sum(-1) / 0.05)
        joints = torch.sin(torch.cat([pose[:, :6], pose[:, 8:14]], dim=-1) * 3.0)
        rows.append({"state": state, "pose": pose, "joints": joints, "chunk": chunk})
        p_left, p_right, grip = executed[:, -1], pos_right[:, k - 1], grip_cmd
    final_pose = _pose(p_left, p_right, quat, grip)
    final_state = torch.cat([p_left, goal, p_right], dim=-1)
    final_joints = torch.sin(torch.cat([final_pose[:, :6], final_pose[:, 8:14]], dim=-1) * 3.0)
    success = (p_left - goal).norm(dim=-1) < 0.05

    # discounted returns over steps, then read off at decision steps
    rtg_steps = torch.zeros_like(step_rewards)
    acc = torch.zeros(e)
    for j in reversed(range(step_rewards.shape[1])):
        acc = step_rewards[:, j] + gamma * acc
        rtg_steps[:, j] = acc
    disc = gamma ** torch.arange(k).float()
    out = []
    for d, row in enumerate(rows):
        nxt = rows[d + 1] if d + 1 < decisions else {"state": final_state, "pose": final_pose, "joints": final_joints}
        rtg = rtg_steps[:, d * k]
        if returns == "smooth":
            rtg = smooth_return(row["state"], row["chunk"])
        out.append(
            TensorDict(
                {
                    keys.OBS: {"state": row["state"], "pose": row["pose"], "joints": row["joints"]},
                    keys.CHUNK: row["chunk"],
                    keys.EXEC_LEN: torch.full((e,), k, dtype=torch.int64),
                    keys.RETURN_TO_GO: rtg.float(),
                    keys.REWARD_K: (step_rewards[:, d * k : (d + 1) * k] * disc).sum(-1),
                    keys.NEXT_OBS: {"state": nxt["state"], "pose": nxt["pose"], "joints": nxt["joints"]},
                    keys.DONE_K: torch.full((e,), d == decisions - 1, dtype=torch.bool),
                    keys.SUCCESS: success.clone(),
                    keys.EPISODE: torch.arange(e, dtype=torch.int64),
                    keys.DECISION_T: torch.full((e,), d * k, dtype=torch.int64),
                    keys.VARIANT: torch.arange(e, dtype=torch.int64) % 4,
                },
                batch_size=[e],
            )
        )
    return torch.cat(out)


def make_gym_decisions(
    num_rows: int, *, state_dim: int = 5, chunk_len: int = 1, action_dim: int = 3, seed: int = 0
) -> TensorDict:
    """Gym-style rows: no pose, no joints, ``D = action_dim``; return a smooth function of both."""
    g = torch.Generator().manual_seed(seed)
    state = torch.randn(num_rows, state_dim, generator=g)
    chunk = torch.rand(num_rows, chunk_len, action_dim, generator=g) * 2 - 1
    rtg = torch.sin(state[:, 0]) + chunk.mean(1).sum(-1)
    return TensorDict(
        {
            keys.OBS: {"state": state},
            keys.CHUNK: chunk,
            keys.RETURN_TO_GO: rtg,
            keys.SUCCESS: rtg > 0,
            keys.EPISODE: torch.arange(num_rows) // 10,
        },
        batch_size=[num_rows],
    )


def split_by_episode(td: TensorDict, val_fraction: float = 0.25) -> tuple[TensorDict, TensorDict]:
    """Hold out whole episodes (the last ``val_fraction`` of the ids), never single rows."""
    episodes = td.get(keys.EPISODE)
    cut = int(math.floor(int(episodes.max()) * (1 - val_fraction)))
    return td[episodes <= cut], td[episodes > cut]


# --------------------------------------------------------------------------------- fixtures


def write_dataset(root, decisions: TensorDict, *, shards: int = 3, gamma: float = GAMMA) -> Path:
    """Write decision rows as a dataset folder (:mod:`rl.data.store`) of ``shards`` shards, episode
    ``e`` in shard ``e % shards`` (so shards interleave episode ids, as workers do), each shard's rows
    in the given order; the step table holds only ``episode`` / ``step`` columns."""
    from rl.data import store

    root = Path(root)
    episodes = decisions.get(keys.EPISODE)
    for j in range(shards):
        part = decisions[episodes % shards == j]
        ids = torch.unique(part.get(keys.EPISODE)).tolist()
        steps = TensorDict(
            {keys.EPISODE: part.get(keys.EPISODE).clone(), keys.STEP: part.get(keys.DECISION_T).clone()},
            batch_size=part.batch_size,
        )
        success = [bool(part.get(keys.SUCCESS)[part.get(keys.EPISODE) == e][0]) for e in ids]
        store.commit_shard(root, f"w{j:02d}", steps, part, {"episodes": ids, "success": success, "steps": part.shape[0]})
    chunk = decisions.get(keys.CHUNK)
    store.write_json_atomic(
        root / store.MANIFEST,
        {
            "schema_version": store.SCHEMA_VERSION,
            "task": "synthetic_reach",
            "gamma": gamma,
            "chunk_len": int(chunk.shape[1]),
            "replan_every": int(decisions.get(keys.EXEC_LEN)[0]),
            "variant_ids": sorted(torch.unique(decisions.get(keys.VARIANT)).tolist()),
            "state_layout": [["p_left", 3], ["goal", 3], ["p_right", 3]],
            "episodes": len(torch.unique(episodes)),
        },
    )
    return root
