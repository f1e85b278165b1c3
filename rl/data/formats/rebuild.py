"""The project's step and decision tables rebuilt from what an external format holds.

A LeRobot or Minari dataset holds frames: per step an observation, an action, a reward and
done flags. From those (plus our side data where there is some, :mod:`rl.data.formats.side`)
:func:`complete_steps` rebuilds the step rows as :class:`rl.data.rollout.RolloutRunner` writes
them (next observations, ``return_to_go``, ``variant``, ...) and :func:`build_decisions` the
decision rows, through the collector's own :func:`rl.data.decisions.decision_rows` and
:func:`rl.data.returns.discounted_return_to_go`, so that an imported dataset's rows are computed
exactly as a collected one's. The exporters run the same rebuild on the frames they write and
compare it with the original tables bit for bit: whatever it does not reproduce is stored in the
side file, so nothing is lost silently (:func:`rl.data.formats.columns.differing_keys`).

Without side data (a dataset written by another tool), decisions are cut from the step rows:
one every ``replan_every`` steps, its chunk the window of the next ``chunk_len`` executed
targets, the last target repeated past the episode's end (as :func:`rl.data.imitation.step_windows`
cuts behaviour-cloning rows).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from tensordict import TensorDict

from rl import keys
from rl.data.decisions import decision_rows
from rl.data.returns import discounted_return_to_go

#: decision columns rebuilt from the step rows (the others come from side data, or do not exist)
DERIVED_DECISION_KEYS = (
    keys.OBS,
    keys.EXEC_LEN,
    keys.RETURN_TO_GO,
    keys.REWARD_K,
    keys.NEXT_OBS,
    keys.DONE_K,
    keys.SUCCESS,
    keys.VARIANT,
)
#: step columns rebuilt by complete_steps (no format needs to store them)
DERIVED_STEP_KEYS = (("next", keys.OBS), (keys.RETURN_TO_GO,), (keys.VARIANT,))


@dataclass
class Report:
    """What an import restored from side data, filled in or assumed, and left out."""

    restored: list[str] = field(default_factory=list)
    filled: list[str] = field(default_factory=list)
    dropped: list[str] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {"restored": self.restored, "filled": self.filled, "dropped": self.dropped}

    def lines(self) -> list[str]:
        return (
            [f"restored: {x}" for x in self.restored]
            + [f"filled in: {x}" for x in self.filled]
            + [f"not imported: {x}" for x in self.dropped]
        )


def episode_bounds(episode: torch.Tensor) -> tuple[list[int], list[int], list[int]]:
    """Starts, ends and ids of the runs of equal episode ids of a table ordered by episode."""
    if episode.numel() == 0:
        return [], [], []
    ids, counts = torch.unique_consecutive(episode, return_counts=True)
    if len(set(ids.tolist())) != len(ids):
        raise ValueError("rows of one episode are not contiguous: order the table by episode, then step")
    ends = torch.cumsum(counts, 0)
    return (ends - counts).tolist(), ends.tolist(), ids.tolist()


def positions(lengths: list[int]) -> torch.Tensor:
    """``0..n-1`` within each episode of these lengths (the step index of a format that has none)."""
    return torch.cat([torch.arange(n, dtype=torch.int64) for n in lengths]) if lengths else torch.zeros(0, dtype=torch.int64)


def _flag(frames: TensorDict, name: str) -> torch.Tensor | None:
    return frames.get(("next", name)).to(torch.bool) if ("next", name) in frames.keys(True) else None


def complete_steps(
    frames: TensorDict,
    *,
    gamma: float,
    final_obs: TensorDict | None = None,
    variants: torch.Tensor | None = None,
    report: Report | None = None,
) -> TensorDict:
    """Step rows from ``frames`` (ordered by episode, then step).

    ``frames`` holds ``("observation", ...)``, ``"action"``, ``("next", "reward")`` ``[N, 1]``,
    ``"episode"`` and ``"step"``, and optionally ``"target"``, ``("next", "done" | "terminated" |
    "truncated" | "success")`` and further columns (kept as they are). ``final_obs``: the next
    observation of each episode's last step ``[E]`` (else its own observation is repeated);
    ``variants``: each episode's variant ``[E]`` (else 0). ``report`` collects what was filled in.
    """
    note = report.filled.append if report is not None else (lambda _msg: None)
    n = frames.batch_size[0]
    ep = frames.get(keys.EPISODE)
    starts, ends, ids = episode_bounds(ep)
    last = torch.zeros(n, dtype=torch.bool)
    last[torch.tensor(ends, dtype=torch.int64) - 1] = True
    obs = frames.get(keys.OBS)
    next_obs = _next_obs(obs, last, final_obs, note)
    terminated, truncated, done, success = _flags(frames, last, note)
    rewards = frames.get(keys.REWARD)
    flat = rewards.reshape(n)
    rtg = torch.cat([discounted_return_to_go(flat[s:e], gamma) for s, e in zip(starts, ends)]) if n else flat.clone()
    if keys.TARGET in frames.keys():
        target = frames.get(keys.TARGET)
    else:
        target = frames.get(keys.ACTION).clone()
        note("target: the action (the source has no separate policy target)")
    lengths = torch.tensor([e - s for s, e in zip(starts, ends)], dtype=torch.int64)
    if variants is None:
        variants = torch.zeros(len(ids), dtype=torch.int64)
        note("variant: 0 for every episode")
    steps = TensorDict(
        {
            keys.OBS: obs,
            keys.TARGET: target,
            keys.ACTION: frames.get(keys.ACTION),
            "next": TensorDict(
                {
                    keys.OBS: next_obs,
                    "reward": rewards,
                    "done": done,
                    "terminated": terminated,
                    "truncated": truncated,
                    "success": success,
                },
                batch_size=[n],
            ),
            keys.EPISODE: ep,
            keys.STEP: frames.get(keys.STEP),
            keys.VARIANT: torch.repeat_interleave(variants.to(torch.int64), lengths),
            keys.RETURN_TO_GO: rtg,
        },
        batch_size=[n],
    )
    have = set(steps.keys(True, True))
    for k, v in frames.items(True, True):  # further columns (DIK errors, ...) as they are
        if k not in have:
            steps.set(k, v)
    return steps


def _next_obs(obs: TensorDict, last: torch.Tensor, final_obs: TensorDict | None, note: Callable[[str], None]) -> TensorDict:
    """Each step's next observation: the next frame's, and at an episode's ``last`` step ``final_obs`` (or its own)."""
    next_obs = TensorDict({}, batch_size=obs.batch_size)
    for name, v in obs.items():
        nv = torch.empty_like(v)
        nv[:-1] = v[1:]
        if final_obs is not None and name in final_obs.keys():
            nv[last] = final_obs.get(name).to(v.dtype)
        else:
            nv[last] = v[last]
            note(
                f"next_obs {name!r} of each episode's last step: the source has no observation after it, so it repeats the last one"
            )
        next_obs.set(name, nv)
    return next_obs


def _flags(
    frames: TensorDict, last: torch.Tensor, note: Callable[[str], None]
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """``terminated``, ``truncated``, ``done`` and ``success`` ``[N, 1]``: the frames' own, what they lack filled in,
    and an episode that ends without a done flag truncated on its last step."""
    n = frames.batch_size[0]
    terminated, truncated, done = _flag(frames, "terminated"), _flag(frames, "truncated"), _flag(frames, "done")
    zeros = torch.zeros(n, 1, dtype=torch.bool)
    if terminated is None:
        terminated = done.clone() if done is not None else zeros.clone()
        note("next.terminated: " + ("taken from next.done (a done step is a terminal one)" if done is not None else "false"))
    if truncated is None:
        truncated = zeros.clone()
        note("next.truncated: false, except where an episode ends without a done flag")
    # every recorded episode ends done; a source that stopped recording without a flag was cut off
    cut = last[:, None] & ~(terminated | truncated)
    if bool(cut.any()):
        truncated = truncated | cut
        note(f"next.truncated: true on the last step of {int(cut.sum())} episode(s) that end without a done flag")
    done = (done if done is not None else terminated | truncated) | cut
    success = _flag(frames, "success")
    if success is None:
        success = zeros.clone()
        note("next.success: false (the source has no success signal)")
    return terminated, truncated, done, success


def build_decisions(
    steps: TensorDict, *, gamma: float, side: TensorDict | None = None, chunk_len: int = 16, replan_every: int = 8
) -> TensorDict:
    """Decision rows of ``steps`` (ordered by episode, then step).

    ``side``: the decisions' own columns from side data, ordered by episode then ``t``
    (``"episode"``, ``"t"``, ``"chunk"`` and any others, e.g. ``sim_state``, ``info``): the
    decisions are exactly those. Without it, one decision every ``replan_every`` steps whose chunk
    is the window of the next ``chunk_len`` targets.
    """
    if replan_every < 1 or chunk_len < 1 or replan_every > chunk_len:
        raise ValueError(f"need 1 <= replan_every <= chunk_len, got replan_every={replan_every}, chunk_len={chunk_len}")
    starts, ends, ids = episode_bounds(steps.get(keys.EPISODE))
    if side is not None:
        s_starts, s_ends, s_ids = episode_bounds(side.get(keys.EPISODE))
        if s_ids != ids:
            raise ValueError("the side data's decisions belong to other episodes than the frames")
        extra = [k for k in side.keys() if k not in (keys.EPISODE, keys.DECISION_T, keys.CHUNK)]
    obs, next_obs = steps.get(keys.OBS), steps.get(("next", keys.OBS))
    rewards, terminated = steps.get(keys.REWARD), steps.get(keys.TERMINATED)
    rtg, target, success, variant = (steps.get(k) for k in (keys.RETURN_TO_GO, keys.TARGET, keys.SUCCESS_NEXT, keys.VARIANT))
    out = []
    for j, (s, e, ep) in enumerate(zip(starts, ends, ids)):
        n = e - s
        if side is not None:
            rows = side[s_starts[j] : s_ends[j]]
            ts = rows.get(keys.DECISION_T).tolist()
            chunks = rows.get(keys.CHUNK)
            extras = {k: rows.get(k) for k in extra}
        else:
            ts = list(range(0, n, replan_every))
            window = (torch.tensor(ts, dtype=torch.int64)[:, None] + torch.arange(chunk_len)[None, :]).clamp_max(n - 1)
            chunks = target[s:e][window]
            extras = {}
        out.append(
            decision_rows(
                obs[s:e],
                next_obs[s:e],
                rewards[s:e].reshape(n),
                terminated[s:e].reshape(n),
                rtg[s:e],
                ts,
                chunks,
                success=bool(success[s:e].any()),
                episode=int(ep),
                variant=int(variant[s]),
                gamma=gamma,
                extras=extras,
            )
        )
    return torch.cat(out) if out else TensorDict({}, batch_size=[0])
