"""Minari: write a project dataset as a Minari dataset, and read one (ours or anyone's) back.

Written and read through the ``minari`` package itself (``minari.create_dataset_from_buffers``,
``minari.load_dataset`` / ``MinariDataset.iterate_episodes``), with its Arrow storage (pyarrow;
``minari.data_format=hdf5`` needs ``h5py``), so Minari's own tools and loaders read what is
written here.

**Where it goes.** ``out=`` is a Minari datasets root (``null``: Minari's own,
``$MINARI_DATASETS_PATH`` or ``~/.minari/datasets``); the dataset is ``<out>/<dataset_id>``,
``dataset_id`` defaulting to ``chunk-rerank/<dataset folder name>-v0``. Load it with
``MINARI_DATASETS_PATH=<out>`` and ``minari.load_dataset(dataset_id)``.

**Spaces and fields.** Gym tasks (``gym:<id>``) keep the gymnasium env's spec (so
``dataset.recover_environment()`` works) with its observation and action Boxes (the recorded
float32 values). The project's robot tasks are no registered gymnasium envs: their spaces are the
torchrl ``TaskEnv`` specs, ``Dict(state, pose, joints)`` observations and a ``Box`` of the 12
joint commands bounded by the joint limits. Per episode: ``observations`` (``n + 1``: the step
rows' observations and the one after the last step), ``actions`` (``"action"``), ``rewards``,
``terminations``, ``truncations``, and ``infos`` (``n + 1`` rows, gymnasium's convention: row
``t + 1`` is what step ``t`` reported, row 0 the reset's, zeros here) with ``success``,
``pose_target`` (the policy's pose target, where it differs from the action) and the DIK
residuals. Each episode's metadata carries its project ``variant`` and ``chunk_rerank_episode``
id. The decision rows (full sampled chunks, ``sim_state``, ``info``) and the manifest go to the
side file next to ``data/`` (:mod:`rl.data.formats.side`).

**Reading** a Minari dataset written elsewhere: a Box observation is ``("observation",
"state")`` (flattened), a Dict of Boxes likewise (its parts concatenated in the space's order,
named in the state layout), unless its keys are the project's ``state`` / ``pose`` / ``joints``;
Box actions are ``"action"`` and ``"target"``; ``infos["success"]`` or ``infos["is_success"]``
is the success flag where present. Discrete action spaces are refused (chunk critics score real
vectors). The episodes' columns are read in :mod:`rl.data.formats.minari_episodes`.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import warnings
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict

from rl import keys
from rl.data.formats import side as side_data
from rl.data.formats.columns import ColumnSpec, Key, column_name, leaves, same_leaf
from rl.data.formats.config import ExportConfig, MinariExportConfig
from rl.data.formats.importing import Source
from rl.data.formats.minari_episodes import OBS_PARTS, foreign_columns, side_columns
from rl.data.formats.rebuild import DERIVED_STEP_KEYS, Report, positions

NATIVE = {keys.ACTION: "actions", keys.REWARD: "rewards", keys.TERMINATED: "terminations", keys.TRUNCATED: "truncations"}
INFO_NAMES = {(keys.TARGET,): "pose_target", keys.SUCCESS_NEXT: "success"}


def as_tuple(key) -> Key:
    return (key,) if isinstance(key, str) else tuple(key)


def _info_name(key: Key) -> str:
    return INFO_NAMES.get(key, column_name(key[1:] if key[0] == "next" else key))


def default_id(ds) -> str:
    import re

    name = re.sub(r"[^-_\w]", "_", Path(ds.root).name).strip("-_") or "dataset"
    return f"chunk-rerank/{name}-v0"


def datasets_root(out: str | None) -> Path:
    from minari.storage.datasets_root_dir import get_dataset_path

    return Path(out).expanduser().resolve() if out else Path(get_dataset_path())


@contextmanager
def _root(root: Path):
    """Minari places datasets under ``$MINARI_DATASETS_PATH``: point it at ``root`` meanwhile."""
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def _spaces(ds, steps: TensorDict):
    """Observation space, action space and gymnasium env spec (or None) of a project dataset."""
    import gymnasium as gym

    task = str(ds.manifest["task"])
    inf = np.float32(np.inf)
    from rl.envs.gym_names import family_of, split_task_name

    family = family_of(task)
    if family is not None:
        from rl.envs.config import task_config
        from rl.envs.registry import task_from_config

        gym_id = split_task_name(task)
        recorded = task_config(ds.manifest.get("task_config") or {"name": family, "id": gym_id})
        gym_task = task_from_config(recorded)
        o, a = gym_task.observation_space, gym_task.action_space
        obs = gym.spaces.Box(
            np.broadcast_to(o.low, o.shape).astype(np.float32),
            np.broadcast_to(o.high, o.shape).astype(np.float32),
            o.shape,
            np.float32,
        )
        act = gym.spaces.Box(
            np.broadcast_to(a.low, a.shape).astype(np.float32),
            np.broadcast_to(a.high, a.shape).astype(np.float32),
            a.shape,
            np.float32,
        )
        if family != "gym":  # Meta-World registers one gymnasium id for all its tasks, not one per task
            return obs, act, None
        spec = gym.spec(gym_id)
        limit = recorded.max_episode_steps
        if limit is not None:  # the episode length the data were collected with (a copy: the registry's spec stays)
            spec = dataclasses.replace(spec, max_episode_steps=int(limit))
        return obs, act, spec
    from rl.envs.registry import task_class

    sim = task_class(task)()
    obs = gym.spaces.Dict(
        {
            name: gym.spaces.Box(-inf, inf, tuple(steps.get((keys.OBS, name)).shape[1:]), np.float32)
            for name in OBS_PARTS
            if (keys.OBS, name) in steps.keys(True)
        }
    )
    act = gym.spaces.Box(sim.index.lower.astype(np.float32), sim.index.upper.astype(np.float32), (keys.JOINT_DIM,), np.float32)
    return obs, act, None


def _pad_front(x: np.ndarray):
    """An info array of ``n + 1`` rows (row 0: the reset's); scalars as a list, since Minari's arrow
    storage cannot decode one-dimensional info arrays (minari 0.5.4, ``_decode_info``)."""
    x = np.concatenate([np.zeros_like(x[:1]), x])
    return x.reshape(-1).tolist() if x.ndim == 1 or x.shape[1:] == (1,) else x


def export(ds, out: str | None, cfg: ExportConfig, *, side: bool = True) -> dict:
    """Write ``ds`` as the Minari dataset ``<out>/<dataset_id>`` (options: ``cfg.minari``, ``cfg.overwrite``)."""
    from minari.dataset.minari_dataset import parse_dataset_id

    opts = cfg.minari
    dataset_id = str(opts.dataset_id or default_id(ds))
    parse_dataset_id(dataset_id)  # a malformed id: minari's one-line ValueError
    root = datasets_root(out)
    target = root / dataset_id
    _clear_target(target, bool(cfg.overwrite))
    steps, manifest = ds.steps(), ds.manifest
    if steps.shape[0] == 0:
        raise ValueError(f"{ds.root} holds no episodes; nothing to export")
    obs_space, act_space, env_spec = _spaces(ds, steps)
    obs_keys, columns = _export_columns(steps, obs_space)
    plan = side_data.plan(ds, [c.key for c in columns], columns, final_obs_in_format=True)
    buffers = _buffers(steps, obs_keys, columns, plan.lengths, obs_space, act_space)
    description = opts.description or (
        f"chunk-rerank dataset of task {manifest['task']}: {len(buffers)} episodes "
        f"of policy {(manifest.get('policy') or {}).get('name')}, from {ds.root}"
    )
    with _root(root), warnings.catch_warnings():
        # minari warns about every optional metadata field left unset (author, code_permalink, ...)
        warnings.filterwarnings("ignore", message=r".*is set to None.*", category=UserWarning)
        warnings.filterwarnings("ignore", message=r"env_spec is None.*", category=UserWarning)
        try:
            _create(dataset_id, buffers, (obs_space, act_space, env_spec), manifest, opts, description, plan)
        except ImportError as err:  # the hdf5 format without h5py
            shutil.rmtree(target, ignore_errors=True)
            raise ValueError(
                f"minari.data_format={str(opts.data_format)!r} needs a package that is not installed: {err}"
            ) from err
        except BaseException:
            shutil.rmtree(target, ignore_errors=True)
            raise
    if side:
        side_data.write(target, plan)
    return {
        "format": "minari",
        "out": str(target),
        "dataset_id": dataset_id,
        "datasets_root": str(root),
        "episodes": len(buffers),
        "frames": int(steps.shape[0]),
        "side_data": side,
        "dropped": [] if side else side_data.dropped_without(plan),
        "load": f"MINARI_DATASETS_PATH={root} python -c \"import minari; minari.load_dataset('{dataset_id}')\"",
    }


def _clear_target(target: Path, overwrite: bool) -> None:
    """Make way for the dataset at ``target``: refused where one is there and not ``overwrite``, or it is no Minari dataset."""
    if target.exists():
        if not overwrite:
            raise ValueError(
                f"{target} already exists; choose another minari.dataset_id= or out=, or pass overwrite=true to replace it"
            )
        if not (target / "data" / "metadata.json").exists():
            raise ValueError(
                f"{target} is not a Minari dataset (no data/metadata.json); overwrite=true replaces only such a folder"
            )
        shutil.rmtree(target)


def _export_columns(steps: TensorDict, obs_space) -> tuple[list[Key], list[ColumnSpec]]:
    """The observation keys and every step column as Minari stores it: observations, its own fields, then the infos."""
    import gymnasium as gym

    obs_keys = [k for k, _ in leaves(steps.get(keys.OBS))]
    derived = {k for k, _ in leaves(steps) if any(k[: len(d)] == d for d in DERIVED_STEP_KEYS)}
    derived |= {(keys.EPISODE,), (keys.STEP,), keys.DONE, *[(keys.OBS, *k) for k in obs_keys], *[as_tuple(k) for k in NATIVE]}
    info_keys = [
        k for k, v in leaves(steps) if k not in derived and not (k == (keys.TARGET,) and same_leaf(v, steps.get(keys.ACTION)))
    ]
    gym_task = isinstance(obs_space, gym.spaces.Box)
    columns = [
        ColumnSpec.of((keys.OBS, *k), steps.get((keys.OBS, *k)), column="observations" if gym_task else f"observations/{k[0]}")
        for k in obs_keys
    ]
    columns += [ColumnSpec.of(as_tuple(k), steps.get(k), column=name) for k, name in NATIVE.items()]
    columns += [ColumnSpec.of(k, steps.get(k), column=f"infos/{_info_name(k)}") for k in info_keys]
    return obs_keys, columns


def _buffers(steps: TensorDict, obs_keys: list[Key], columns: list[ColumnSpec], lengths: list[int], obs_space, act_space) -> list:
    """One Minari ``EpisodeBuffer`` per episode (``lengths``: the episodes' step counts, in row order)."""
    import gymnasium as gym
    from minari.data_collector.episode_buffer import EpisodeBuffer

    gym_task = isinstance(obs_space, gym.spaces.Box)
    arrays = {c.column: steps.get(c.key).numpy() for c in columns}
    nxt = {k: steps.get(("next", keys.OBS, *k)).numpy() for k in obs_keys}
    buffers, start = [], 0
    for i, n in enumerate(lengths):
        s, e = start, start + n
        start = e
        obs = {k[0]: np.concatenate([arrays[c.column][s:e], nxt[k][e - 1 : e]]) for k, c in zip(obs_keys, columns)}
        if gym_task:
            obs = obs["state"].reshape(n + 1, *obs_space.shape)
        buffers.append(
            EpisodeBuffer(
                id=i,
                observations=obs,
                actions=arrays["actions"][s:e].reshape(n, *act_space.shape),
                rewards=arrays["rewards"][s:e].reshape(n),
                terminations=arrays["terminations"][s:e].reshape(n),
                truncations=arrays["truncations"][s:e].reshape(n),
                infos={
                    c.column[len("infos/") :]: _pad_front(arrays[c.column][s:e]) for c in columns if c.column.startswith("infos/")
                },
            )
        )
    return buffers


def _create(
    dataset_id: str,
    buffers: list,
    spaces: tuple,
    manifest: dict,
    opts: MinariExportConfig,
    description: str,
    plan: side_data.SideData,
) -> None:
    """Minari writes the dataset from the buffers; each episode's metadata gets its project id and variant."""
    import minari

    obs_space, act_space, env_spec = spaces
    dataset = minari.create_dataset_from_buffers(
        dataset_id,
        buffers,
        env=env_spec,
        observation_space=obs_space,
        action_space=act_space,
        algorithm_name=str((manifest.get("policy") or {}).get("name", "unknown")),
        author=opts.author,
        author_email=opts.author_email,
        code_permalink=opts.code_permalink,
        description=description,
        data_format=str(opts.data_format),
    )
    dataset.storage.update_episode_metadata(
        [{"chunk_rerank_episode": int(e), "variant": int(v)} for e, v in zip(plan.episodes, plan.variants)],
        range(len(buffers)),
    )


# ----------------------------------------------------------------------------- reading
def _open(path: str):
    """The MinariDataset that ``path`` names (a dataset folder, its ``data/`` folder, or a dataset
    id under Minari's datasets root) and the folder its side data would be in."""
    import minari

    p = Path(path).expanduser()
    if p.is_dir():
        data = p / "data" if (p / "data").is_dir() else p
        if not (data / "metadata.json").exists():
            raise FileNotFoundError(f"{p} is not a Minari dataset: no data/metadata.json")
        return minari.MinariDataset(data), data.parent
    root = datasets_root(None)
    try:
        return minari.load_dataset(path), root / path
    except (FileNotFoundError, ValueError) as err:
        raise FileNotFoundError(
            f"no Minari dataset {path!r}: not a folder, nor a dataset id under {root} "
            f"(set MINARI_DATASETS_PATH to the root it is in): {err}"
        ) from err


def read(path: str) -> Source:
    """The episodes of the Minari dataset ``path``, with our side data where it matches them."""
    dataset, folder = _open(path)
    episodes = list(dataset.iterate_episodes())
    if not episodes:
        raise ValueError(f"Minari dataset {path!r} holds no episodes")
    report = Report()
    lengths = [len(e) for e in episodes]
    side = side_data.read(folder)
    if side is not None and not side.matches(lengths):
        report.dropped.append(
            f"the chunk-rerank side data in {folder} (its episodes do not match the dataset's: "
            "edited with other tools?); imported from the episodes alone"
        )
        side = None
    src = Source(format="minari", path=str(path), frames=TensorDict({}, batch_size=[sum(lengths)]), report=report)
    if side is not None:
        cols, final, dtypes = side_columns(episodes, side)
        src.side, src.task = side, str(side.manifest.get("task"))
        ids = side.episodes
    else:
        cols, final, dtypes = foreign_columns(dataset, episodes, path, src)
        ids = [int(e.id) for e in episodes]
    frames = TensorDict({}, batch_size=[sum(lengths)])
    for k, parts in cols.items():
        frames.set(k, torch.from_numpy(np.ascontiguousarray(np.concatenate(parts).astype(dtypes[k]))))
    frames.set(keys.EPISODE, torch.repeat_interleave(torch.tensor(ids, dtype=torch.int64), torch.tensor(lengths)))
    frames.set(keys.STEP, positions(lengths))
    src.frames = frames
    dtype_of = {c.key[-1]: c.dtype for c in side.columns if c.column.startswith("observations")} if side else {}
    src.final_obs = TensorDict(
        {
            k: torch.from_numpy(np.ascontiguousarray(np.concatenate(v).astype(dtype_of.get(k, "float32"))))
            for k, v in final.items()
        },
        batch_size=[len(episodes)],
    )
    return src
