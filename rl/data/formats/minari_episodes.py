"""A Minari dataset's episodes as the project's step columns (:func:`rl.data.formats.minari.read`):
where our side data says each column is stored, or, for a dataset written by another tool, by its
observation and action spaces.
"""

from __future__ import annotations

import numpy as np

from rl import keys
from rl.data.formats import side as side_data
from rl.data.formats.columns import Key
from rl.data.formats.importing import Source
from rl.data.formats.rebuild import Report

OBS_PARTS = ("state", "pose", "joints")


def _flat(x: np.ndarray, rows: int) -> np.ndarray:
    """``x`` as ``[rows, d]``."""
    return np.asarray(x).reshape(rows, -1)


def _foreign_obs(space, observations, report: Report) -> tuple[dict[str, np.ndarray], list]:
    """An episode's observations by their space, as observation parts, and the state layout they make."""
    import gymnasium as gym

    if isinstance(space, gym.spaces.Box):
        x = np.asarray(observations)
        return {"state": _flat(x, x.shape[0])}, [["observation", int(np.prod(space.shape))]]
    if isinstance(space, gym.spaces.Dict) and all(isinstance(s, gym.spaces.Box) for s in space.spaces.values()):
        rows = len(next(iter(observations.values())))
        if set(space.spaces) <= set(OBS_PARTS) and "state" in space.spaces:
            return {k: _flat(observations[k], rows) for k in space.spaces}, [["state", int(np.prod(space["state"].shape))]]
        parts = [_flat(observations[k], rows) for k in space.spaces]
        report.filled.append(f"observation.state: the Dict observation's parts {list(space.spaces)} concatenated")
        return {"state": np.concatenate(parts, 1)}, [[k, int(p.shape[1])] for k, p in zip(space.spaces, parts)]
    raise ValueError(f"observation space {space} is not supported: the critics here need Box observations (or a Dict of Boxes)")


def _add(cols: dict, key, value: np.ndarray) -> None:
    """Append one episode's part of column ``key``."""
    cols.setdefault(key, []).append(value)


def side_columns(episodes: list, side: side_data.SideData) -> tuple[dict, dict, dict]:
    """The columns of the episodes, read where our side data says each is stored; the observation after
    each episode's last step; each column's dtype."""
    cols: dict[Key, list[np.ndarray]] = {}
    final: dict[str, list[np.ndarray]] = {}
    for ep in episodes:
        n = len(ep)
        for c in side.columns:
            name, _, part = c.column.partition("/")
            if name == "observations":
                x = ep.observations[part] if part else ep.observations
                _add(cols, c.key, np.asarray(x)[:-1].reshape(n, *c.shape))
                _add(final, c.key[-1], np.asarray(x)[-1:].reshape(1, *c.shape))
            elif name == "infos":
                _add(cols, c.key, np.asarray(ep.infos[part])[1:].reshape(n, *c.shape))
            else:
                _add(cols, c.key, np.asarray(getattr(ep, name)).reshape(n, *c.shape))
    return cols, final, {c.key: c.dtype for c in side.columns}


def foreign_columns(dataset, episodes: list, path: str, src: Source) -> tuple[dict, dict, dict]:
    """A dataset written elsewhere read by its spaces (the task, config and state layout set on ``src``):
    the step columns, the observation after each episode's last step, each column's dtype."""
    import gymnasium as gym

    report = src.report
    act = dataset.action_space
    if not isinstance(act, gym.spaces.Box):
        raise ValueError(f"Minari dataset {path!r} has action space {act}; chunk critics need a Box of real-valued actions")
    cols: dict[Key, list[np.ndarray]] = {}
    final: dict[str, list[np.ndarray]] = {}
    layout: list = []
    for ep in episodes:
        n = len(ep)
        obs, layout = _foreign_obs(dataset.observation_space, ep.observations, report if not cols else Report())
        for k, v in obs.items():
            _add(cols, (keys.OBS, k), v[:-1])
            _add(final, k, v[-1:])
        _add(cols, (keys.ACTION,), _flat(ep.actions, n))
        _add(cols, keys.REWARD, np.asarray(ep.rewards).reshape(n, 1))
        _add(cols, keys.TERMINATED, np.asarray(ep.terminations).reshape(n, 1))
        _add(cols, keys.TRUNCATED, np.asarray(ep.truncations).reshape(n, 1))
        flag = next((f for f in ("success", "is_success") if f in ep.infos), None)
        if flag is not None:
            _add(cols, keys.SUCCESS_NEXT, np.asarray(ep.infos[flag])[1:].reshape(n, 1))
    dtypes = {k: ("bool" if k in (keys.TERMINATED, keys.TRUNCATED, keys.SUCCESS_NEXT) else "float32") for k in cols}
    for k, v in cols.items():
        if dtypes[k] == "float32" and v[0].dtype != np.float32:
            report.filled.append(f"{'.'.join(k)}: cast from {v[0].dtype} to float32")
    infos = sorted({name for ep in episodes[:1] for name in ep.infos})
    if keys.SUCCESS_NEXT not in cols:
        report.filled.append("next.success: false (no infos['success'] or infos['is_success'])")
    report.dropped.extend(f"infos[{name!r}]" for name in infos if name not in ("success", "is_success"))
    spec = dataset.env_spec
    src.task = f"gym:{spec.id}" if spec is not None else f"minari:{dataset.id}"
    src.task_config = {"name": "gym", "id": spec.id} if spec is not None else {"name": src.task}
    src.state_layout = layout
    return cols, final, dtypes
