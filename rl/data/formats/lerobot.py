"""LeRobot dataset v3.0: write a project dataset as one, and read one (ours or anyone's) back.

**Why pyarrow and not the ``lerobot`` package.** LeRobot's releases pin torch below this
project's (``torch==2.13.0``) and bring HF ``datasets``, ``av`` and the Hub client with them, so
depending on it would break the install. The v3.0 layout is plain Parquet and JSON, so it is
written here with pyarrow, following LeRobot's documentation of the format (``LeRobotDataset
v3.0``: ``meta/info.json``, ``meta/stats.json``, ``meta/tasks.parquet``, ``meta/episodes/``,
``data/``) and the dtypes its loader maps features to (a feature of shape ``(1,)`` is a scalar
column, a vector a fixed-size list). ``tests/rl/data/formats/test_lerobot.py`` checks a written
dataset against each documented field.

Layout written::

    meta/info.json         codebase_version "v3.0", robot_type, fps, features (dtype, shape, names),
                           total_episodes / total_frames / total_tasks, splits {"train": "0:E"},
                           chunks_size, data_files_size_in_mb, video_files_size_in_mb, data_path,
                           video_path (null: the project records no camera frames)
    meta/stats.json        per feature: min, max, mean, std, count, q01, q10, q50, q90, q99
    meta/tasks.parquet     task_index, indexed by the task string (a pandas index, as LeRobot reads it)
    meta/episodes/chunk-000/file-000.parquet
                           per episode: episode_index, tasks, length, data/chunk_index, data/file_index,
                           dataset_from_index, dataset_to_index, meta/episodes/chunk_index,
                           meta/episodes/file_index, stats/<feature>/{min,max,mean,std,count}
    data/chunk-XXX/file-XXX.parquet
                           the frames of many episodes per file (a new file past
                           data_files_size_in_mb of in-memory columns, a new chunk every chunks_size files)
    meta/chunk_rerank.json, meta/chunk_rerank/*.parquet
                           the side data (:mod:`rl.data.formats.side`), unless ``side_data=false``

The features' names, the statistics and the ``meta/`` tables are :mod:`rl.data.formats.lerobot_meta`'s.

Frames are the step rows: ``observation.state`` / ``.pose`` / ``.joints`` (the observation
keys), ``action`` (the joint command sent to the actuators, as SO-101 LeRobot datasets record
joint targets), ``action.pose_target`` (the policy's pose target that DIK turned into it; left
out where it equals ``action``, as on gym tasks), ``next.reward``, ``next.done``,
``next.terminated``, ``next.truncated``, ``next.success``, the DIK residuals, and LeRobot's own
``timestamp`` (``frame_index / fps``), ``frame_index`` (the step), ``episode_index`` (0..E-1 in
episode-id order), ``index``, ``task_index``. LeRobot has no place for next observations (the
next frame's observation is one, except after an episode's last frame), episode ids, variants,
the decision rows or simulator states: those go to the side file.

**Reading.** With matching side data the project's tables come back bit for bit. Any other v3
dataset (recorded with ``lerobot-record``, converted, written by hand) is read from its frames:
``observation.state`` (with ``observation.environment_state`` appended when there is one) is
``("observation", "state")``, ``action`` is ``"action"`` and ``"target"`` (``action.pose_target``
the target where present), ``next.reward`` is
required, ``next.done`` / ``.terminated`` / ``.truncated`` / ``.success`` are read where present;
video and image features and any other feature are reported as not imported.
"""

from __future__ import annotations

import json
import os
import shutil
import uuid
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch
from tensordict import TensorDict

from rl import keys
from rl.data.formats import side as side_data
from rl.data.formats.columns import ColumnSpec, Key, column_name, from_arrow, leaves, same_leaf, tensordict_of, to_arrow
from rl.data.formats.config import ExportConfig
from rl.data.formats.importing import Source, check_out
from rl.data.formats.lerobot_meta import episodes_table, feature_names, tasks_table
from rl.data.formats.rebuild import DERIVED_STEP_KEYS, Report
from rl.envs.families import family_part

CODEBASE_VERSION = "v3.0"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
INFO, STATS, TASKS = "meta/info.json", "meta/stats.json", "meta/tasks.parquet"
DEFAULT_FEATURES = ("timestamp", "frame_index", "episode_index", "index", "task_index")
FLAGS = ("done", "terminated", "truncated", "success")


def feature_name(key: Key) -> str:
    """The LeRobot feature a step column is stored as."""
    return "action.pose_target" if key == (keys.TARGET,) else column_name(key)


def _dtype(v: torch.Tensor) -> str:
    return str(v.numpy().dtype)


def _fps(task: str, given: int | None) -> int:
    if given is not None:
        return int(given)
    from rl.envs.registry import task_class

    hz = task_class(task).control_hz
    if not hz:  # a gym env that declares no render_fps
        raise ValueError(f"{task} declares no control rate (render_fps); set lerobot.fps=<its control rate in Hz>")
    return int(round(hz))


def export(ds, out: Path, cfg: ExportConfig, *, side: bool = True) -> dict:
    """Write ``ds`` (an :class:`~rl.data.dataset.EpisodeDataset`) as a LeRobot v3.0 dataset in ``out``
    (options: ``cfg.lerobot``, ``cfg.overwrite``)."""
    opts = cfg.lerobot
    out = Path(out).expanduser().resolve()
    check_out(out, bool(cfg.overwrite), INFO, "a LeRobot dataset")
    steps, manifest = ds.steps(), ds.manifest
    n = steps.shape[0]
    if n == 0:
        raise ValueError(f"{ds.root} holds no episodes; nothing to export")
    fps = _fps(str(manifest["task"]), opts.fps)
    columns, plan = _frame_plan(ds, steps)
    lengths = np.array(plan.lengths, dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    n_eps = len(lengths)
    table, features, raw = _frames(steps, columns, manifest, lengths, fps)

    tmp = out.parent / f".tmp-{out.name}-{uuid.uuid4().hex[:8]}"
    (tmp / "meta").mkdir(parents=True)
    try:
        size_mb = float(opts.data_files_size_in_mb)
        size_mb = int(size_mb) if size_mb.is_integer() else size_mb
        chunks_size = int(opts.chunks_size)
        file_of = _write_data(tmp, table, starts, lengths, size_mb, chunks_size)
        task = str(opts.task or manifest["task"])
        episodes, stats = episodes_table(task, raw, starts, lengths, file_of, chunks_size)
        path = tmp / EPISODES_PATH.format(chunk_index=0, file_index=0)
        path.parent.mkdir(parents=True)
        pq.write_table(episodes, path)
        pq.write_table(tasks_table([task]), tmp / TASKS)
        (tmp / STATS).write_text(json.dumps(stats, indent=1))
        info = {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": opts.robot_type or family_part(str(manifest["task"])).extra("robot_type"),
            "total_episodes": n_eps,
            "total_frames": n,
            "total_tasks": 1,
            "chunks_size": chunks_size,
            "data_files_size_in_mb": size_mb,
            "video_files_size_in_mb": 200,
            "fps": fps,
            "splits": {"train": f"0:{n_eps}"},
            "data_path": DATA_PATH,
            "video_path": None,
            "features": features,
        }
        (tmp / INFO).write_text(json.dumps(info, indent=4))
        if side:
            side_data.write(tmp / "meta", plan)
        if out.exists():
            shutil.rmtree(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        os.rename(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return {
        "format": "lerobot",
        "out": str(out),
        "episodes": n_eps,
        "frames": n,
        "data_files": int(file_of[-1]) + 1,
        "features": list(features),
        "side_data": side,
        "dropped": [] if side else side_data.dropped_without(plan),
    }


def _frame_plan(ds, steps: TensorDict) -> tuple[list[ColumnSpec], side_data.SideData]:
    """The step columns stored as features (not those the import rebuilds, nor a target equal to the
    action) and the side data's plan for what they do not bring back."""
    derived = {k for k, _ in leaves(steps) if any(k[: len(d)] == d for d in DERIVED_STEP_KEYS)} | {(keys.EPISODE,), (keys.STEP,)}
    frame_keys = [
        k for k, v in leaves(steps) if k not in derived and not (k == (keys.TARGET,) and same_leaf(v, steps.get(keys.ACTION)))
    ]
    columns = [ColumnSpec.of(k, steps.get(k), column=feature_name(k)) for k in frame_keys]
    # frame_index holds the step (LeRobot's own column, so not among the feature columns)
    return columns, side_data.plan(ds, [*frame_keys, (keys.STEP,)], columns, final_obs_in_format=False)


def _frames(
    steps: TensorDict, columns: list[ColumnSpec], manifest: dict, lengths: np.ndarray, fps: int
) -> tuple[pa.Table, dict[str, dict], dict[str, np.ndarray]]:
    """The frame table (the feature columns, then LeRobot's own), each column's feature entry, and
    the ``[N, d]`` arrays its statistics are computed on."""
    n = steps.shape[0]
    cols: dict[str, pa.Array] = {}
    features: dict[str, dict] = {}
    raw: dict[str, np.ndarray] = {}  # what the stats are computed on
    for spec in columns:
        v = steps.get(spec.key)
        flat = v.reshape(n) if v.shape[1:] == (1,) else v.reshape(n, -1)
        cols[spec.column] = to_arrow(flat)
        size = int(np.prod(v.shape[1:])) if v.dim() > 1 else 1
        features[spec.column] = {"dtype": _dtype(v), "shape": [size], "names": feature_names(spec.key, size, manifest)}
        raw[spec.column] = flat.numpy().reshape(n, -1)
    frame_index = steps.get(keys.STEP).numpy().astype(np.int64)
    episode_index = np.repeat(np.arange(len(lengths), dtype=np.int64), lengths)
    own = {
        "timestamp": (frame_index / fps).astype(np.float32),
        "frame_index": frame_index,
        "episode_index": episode_index,
        "index": np.arange(n, dtype=np.int64),
        "task_index": np.zeros(n, dtype=np.int64),
    }
    for name, arr in own.items():
        cols[name] = pa.array(arr)
        features[name] = {"dtype": str(arr.dtype), "shape": [1], "names": None}
        raw[name] = arr.reshape(n, 1)
    return pa.table(cols), features, raw


def _write_data(
    tmp: Path, table: pa.Table, starts: np.ndarray, lengths: np.ndarray, size_mb: float, chunks_size: int
) -> np.ndarray:
    """Write the frames as ``data/`` files of whole episodes (a new file once ``size_mb`` of in-memory
    columns is reached, a new chunk every ``chunks_size`` files); returns each episode's file."""
    rows_per_file = max(1, int(size_mb * 1e6 / max(1.0, table.nbytes / table.num_rows)))
    file_of = np.zeros(len(lengths), dtype=np.int64)  # the data file of each episode
    f, rows = 0, 0
    for i, length in enumerate(lengths.tolist()):
        if rows and rows + length > rows_per_file:
            f, rows = f + 1, 0
        file_of[i], rows = f, rows + length
    for f in range(int(file_of[-1]) + 1):
        eps = np.nonzero(file_of == f)[0]
        lo, hi = int(starts[eps[0]]), int(starts[eps[-1]] + lengths[eps[-1]])
        path = tmp / DATA_PATH.format(chunk_index=f // chunks_size, file_index=f % chunks_size)
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table.slice(lo, hi - lo), path)
    return file_of


# ----------------------------------------------------------------------------- reading
def _read_frames(path: Path, info: dict) -> pa.Table:
    files = sorted((path / "data").rglob("*.parquet"))
    if not files:
        raise FileNotFoundError(f"{path} is not a LeRobot dataset: no parquet files under data/")
    features = info.get("features") or {}
    wanted = [k for k, ft in features.items() if ft.get("dtype") not in ("video", "image")]
    tables = []
    for f in files:
        names = set(pq.read_schema(f).names)
        missing = [c for c in ("episode_index", "frame_index") if c not in names]
        if missing:
            raise ValueError(f"{f} lacks LeRobot's frame column(s) {missing}")
        tables.append(pq.read_table(f, columns=[c for c in wanted if c in names] or None))
    table = pa.concat_tables(tables, promote_options="default")
    ep, fi = table.column("episode_index").to_numpy(), table.column("frame_index").to_numpy()
    order = np.lexsort((fi, ep))
    if not np.array_equal(order, np.arange(len(order))):
        table = table.take(pa.array(order))
    return table


def _vector(table: pa.Table, name: str, info: dict, dtype, report: Report, what: str) -> torch.Tensor:
    shape = tuple(int(s) for s in info["features"][name].get("shape") or [1])
    x = from_arrow(table.column(name), None, shape).reshape(table.num_rows, -1)
    if np.dtype(x.dtype) != np.dtype(dtype):
        report.filled.append(f"{what}: {name} cast from {x.dtype} to {np.dtype(dtype)}")
    return torch.from_numpy(np.ascontiguousarray(x.astype(dtype)))


def _foreign(table: pa.Table, info: dict, path: Path, report: Report) -> tuple[TensorDict, list]:
    features = info["features"]
    n = table.num_rows
    have = set(table.column_names)
    used = set(DEFAULT_FEATURES)
    parts = [name for name in ("observation.state", "observation.environment_state") if name in have]
    if not parts:
        raise ValueError(f"{path}: no observation.state feature; a critic needs a low-dimensional state per frame")
    if "action" not in have:
        raise ValueError(f"{path}: no action feature")
    if "next.reward" not in have:
        raise ValueError(
            f"{path}: no next.reward feature; importing for critic training needs rewarded frames "
            "(datasets recorded by lerobot-record have none: add a next.reward column)"
        )
    blocks = [_vector(table, name, info, np.float32, report, "observation") for name in parts]
    frames = TensorDict({keys.STATE: torch.cat(blocks, 1)}, batch_size=[n])
    layout = [[name, int(b.shape[1])] for name, b in zip(parts, blocks)]
    if len(parts) > 1:
        report.filled.append("observation.state: observation.state then observation.environment_state, concatenated")
    used.update(parts)
    for name, key, size in (("observation.pose", keys.POSE, keys.POSE_DIM), ("observation.joints", keys.JOINTS, keys.JOINT_DIM)):
        if name in have and int(np.prod(features[name]["shape"])) == size:
            frames.set(key, _vector(table, name, info, np.float32, report, "observation"))
            used.add(name)
    frames.set(keys.ACTION, _vector(table, "action", info, np.float32, report, "action"))
    if "action.pose_target" in have:  # ours, exported without side data: the policy's pose targets
        frames.set(keys.TARGET, _vector(table, "action.pose_target", info, np.float32, report, "action"))
    frames.set(keys.REWARD, _vector(table, "next.reward", info, np.float32, report, "reward"))
    used.update(("action", "action.pose_target", "next.reward"))
    for flag in FLAGS:
        name = f"next.{flag}"
        if name in have:
            frames.set(("next", flag), _vector(table, name, info, np.bool_, report, "flag"))
            used.add(name)
    for name, ft in features.items():
        if name in used:
            continue
        if ft.get("dtype") in ("video", "image"):
            report.dropped.append(f"{ft['dtype']} feature {name} (critics here read low-dimensional state)")
        else:
            report.dropped.append(f"feature {name} (no project key for it)")
    if int(info.get("total_tasks", 1)) > 1:
        report.dropped.append(f"task_index ({info['total_tasks']} tasks): the critics here are not task-conditioned")
    return frames, layout


def read(path: str | Path) -> Source:
    """The frames of the LeRobot v3 dataset in ``path``, with our side data where it matches them."""
    path = Path(path).expanduser()
    if not path.is_dir():
        raise FileNotFoundError(f"{path}: no such folder (path= names a LeRobot dataset folder, the one holding meta/ and data/)")
    if not (path / INFO).exists():
        raise FileNotFoundError(f"{path} is not a LeRobot dataset: no {INFO}")
    info = json.loads((path / INFO).read_text())
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3."):
        raise ValueError(
            f"{path}: LeRobot codebase_version {version!r}; this importer reads v3.x "
            "(convert older datasets with LeRobot's convert_dataset_v21_to_v30)"
        )
    table = _read_frames(path, info)
    report = Report()
    ep = table.column("episode_index").to_numpy()
    _, lengths = np.unique(ep, return_counts=True)
    side = side_data.read(path / "meta")
    if side is not None and not side.matches(lengths.tolist()):
        report.dropped.append(
            "the chunk-rerank side data in meta/ (its episodes do not match the frames: "
            "edited with other tools?); imported from the frames alone"
        )
        side = None
    src = Source(format="lerobot", path=str(path), frames=TensorDict({}, batch_size=[table.num_rows]), report=report)
    if side is not None:
        frames = tensordict_of(table, side.columns)
        ids = torch.tensor(side.episodes, dtype=torch.int64)
        src.side, src.task = side, str(side.manifest.get("task"))
    else:
        frames, src.state_layout = _foreign(table, info, path, report)
        ids = torch.as_tensor(np.unique(ep), dtype=torch.int64)
        src.task = f"lerobot:{path.resolve().name}"
    frames.set(keys.EPISODE, torch.repeat_interleave(ids, torch.as_tensor(lengths)))
    frames.set(keys.STEP, torch.as_tensor(table.column("frame_index").to_numpy().astype(np.int64)))
    src.frames = frames
    return src
