"""The metadata of a LeRobot v3.0 dataset written by :func:`rl.data.formats.lerobot.export`: the
features' names (``meta/info.json``), per-episode and dataset statistics (``meta/episodes/``,
``meta/stats.json``) and the tasks table (``meta/tasks.parquet``).
"""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa

from rl import keys
from rl.data.formats.columns import Key, to_arrow
from rl.envs.families import family_part
from rl.robot.model import ARMS, JOINT_NAMES

QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
POSE_NAMES = [f"{arm}.{c}" for arm in ARMS for c in ("x", "y", "z", "qw", "qx", "qy", "qz", "gripper")]


def feature_names(key: Key, size: int, manifest: dict) -> list[str] | None:
    """The ``names`` of a step column's feature entry in ``meta/info.json`` (``None`` where it has none)."""
    if key == keys.STATE:
        names = [f"{b}[{i}]" for b, n in manifest.get("state_layout", []) for i in range(n)]
        return names if len(names) == size else None
    if key in (keys.POSE, (keys.TARGET,)) and size == len(POSE_NAMES):
        return POSE_NAMES
    if (
        key in (keys.JOINTS, (keys.ACTION,))
        and size == len(JOINT_NAMES)
        and family_part(str(manifest.get("task", ""))).extra("joint_names", False)
    ):
        return list(JOINT_NAMES)
    if key in ((keys.DIK_POSITION_ERROR,), (keys.DIK_ORIENTATION_ERROR,)) and size == len(ARMS):
        return list(ARMS)
    return None


def episode_stats(x: np.ndarray, starts: np.ndarray, lengths: np.ndarray) -> dict[str, np.ndarray]:
    """Per-episode min, max, mean, std, count of ``x`` ``[N, d]`` (rows grouped by episode)."""
    x = x.astype(np.float64)
    mean = np.add.reduceat(x, starts, axis=0) / lengths[:, None]
    dev = x - np.repeat(mean, lengths, axis=0)
    std = np.sqrt(np.add.reduceat(dev * dev, starts, axis=0) / lengths[:, None])
    return {
        "min": np.minimum.reduceat(x, starts, axis=0),
        "max": np.maximum.reduceat(x, starts, axis=0),
        "mean": mean,
        "std": std,
        "count": lengths[:, None].astype(np.int64),
    }


def global_stats(x: np.ndarray) -> dict[str, list]:
    """The dataset-wide statistics of ``x`` ``[N, d]`` in ``meta/stats.json`` (with LeRobot's quantiles), as JSON lists."""
    x = x.astype(np.float64)
    out = {"min": x.min(0), "max": x.max(0), "mean": x.mean(0), "std": x.std(0), "count": np.array([x.shape[0]])}
    out.update({name: np.quantile(x, q, axis=0) for name, q in QUANTILES.items()})
    return {k: v.tolist() for k, v in out.items()}


def tasks_table(tasks: list[str]) -> pa.Table:
    """``meta/tasks.parquet``: LeRobot writes a pandas frame indexed by the task string; the pandas
    metadata below is what makes ``pandas.read_parquet`` restore that index (no pandas needed here)."""
    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), "task": pa.array(tasks, pa.string())})
    meta = {
        "index_columns": ["task"],
        "column_indexes": [],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": None},
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
    }
    return table.replace_schema_metadata({b"pandas": json.dumps(meta).encode()})


def episodes_table(
    task: str, raw: dict[str, np.ndarray], starts: np.ndarray, lengths: np.ndarray, file_of: np.ndarray, chunks_size: int
) -> tuple[pa.Table, dict[str, dict]]:
    """``meta/episodes``' table (where each episode's frames are, its per-feature statistics) and the
    dataset's statistics (``meta/stats.json``)."""
    n_eps = len(lengths)
    ep_cols: dict[str, pa.Array] = {
        "episode_index": pa.array(np.arange(n_eps, dtype=np.int64)),
        "tasks": pa.array([[task]] * n_eps, pa.list_(pa.string())),
        "length": pa.array(lengths),
        "data/chunk_index": pa.array(file_of // chunks_size),
        "data/file_index": pa.array(file_of % chunks_size),
        "dataset_from_index": pa.array(starts),
        "dataset_to_index": pa.array(starts + lengths),
        "meta/episodes/chunk_index": pa.array(np.zeros(n_eps, dtype=np.int64)),
        "meta/episodes/file_index": pa.array(np.zeros(n_eps, dtype=np.int64)),
    }
    stats = {}
    for name, x in raw.items():
        for stat, values in episode_stats(x, starts, lengths).items():
            ep_cols[f"stats/{name}/{stat}"] = to_arrow(values)
        stats[name] = global_stats(x)
    return pa.table(ep_cols), stats
