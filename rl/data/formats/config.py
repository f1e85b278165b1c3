"""The configs of ``rerank-export`` (:class:`ExportConfig`) and ``rerank-import`` (:class:`ImportConfig`).

Torch-free, for the commands' front door.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import ClassVar, Optional

from omegaconf import MISSING


class DataFormat(StrEnum):
    lerobot = "lerobot"
    minari = "minari"


class MinariDataFormat(StrEnum):
    arrow = "arrow"
    parquet = "parquet"
    hdf5 = "hdf5"


@dataclass
class LeRobotExportConfig:
    """LeRobot v3.0 options of ``rerank-export format=lerobot`` (:mod:`rl.data.formats.lerobot`).

    Attributes:
        fps: ``null``: the task's control rate (robot tasks 30 Hz; gym: the env's ``render_fps``).
        robot_type: ``null``: ``dual_so101_sim`` for the robot tasks, none for gym tasks.
        task: the task string of ``meta/tasks.parquet``; ``null``: the dataset's task name.
        data_files_size_in_mb: a new data file past this many MB of columns (LeRobot's default).
        chunks_size: files per chunk folder (LeRobot's default).
    """

    fps: Optional[int] = None
    robot_type: Optional[str] = None
    task: Optional[str] = None
    data_files_size_in_mb: float = 100
    chunks_size: int = 1000

    AT_LEAST: ClassVar[dict[str, int]] = {"fps": 1, "chunks_size": 1}


@dataclass
class MinariExportConfig:
    """Minari options of ``rerank-export format=minari`` (:mod:`rl.data.formats.minari`).

    Attributes:
        dataset_id: ``null``: ``chunk-rerank/<dataset folder name>-v0``.
        data_format: ``arrow``, ``parquet`` or ``hdf5`` (``hdf5`` needs h5py).
        author, author_email, code_permalink: the dataset's metadata; ``null``: none.
        description: ``null``: the task, the policy and the episode count.
    """

    dataset_id: Optional[str] = None
    data_format: MinariDataFormat = MinariDataFormat.arrow
    author: Optional[str] = None
    author_email: Optional[str] = None
    code_permalink: Optional[str] = None
    description: Optional[str] = None


@dataclass
class ExportConfig:
    """``rerank-export`` (``configs/export.yaml``): write a dataset in a format other tools read.

    Attributes:
        dataset: the dataset folder to export (required).
        format: ``lerobot`` or ``minari`` (required).
        out: ``lerobot``: the dataset folder; ``minari``: the datasets root (``null``:
            ``$MINARI_DATASETS_PATH`` or ``~/.minari/datasets``).
        overwrite: replace an existing dataset of the same format at ``out``.
        side_data: write the side file of what the format has no place for (read back by
            ``rerank-import``); ``false`` leaves it out and lists what is dropped.
        lerobot: LeRobot's options (:class:`LeRobotExportConfig`).
        minari: Minari's options (:class:`MinariExportConfig`).
    """

    dataset: str = MISSING
    format: DataFormat = MISSING
    out: Optional[str] = None
    overwrite: bool = False
    side_data: bool = True
    lerobot: LeRobotExportConfig = field(default_factory=LeRobotExportConfig)
    minari: MinariExportConfig = field(default_factory=MinariExportConfig)


@dataclass
class ImportConfig:
    """``rerank-import`` (``configs/import.yaml``): read a LeRobot v3.0 or Minari dataset into a
    dataset folder.

    Attributes:
        format: ``lerobot`` or ``minari`` (required).
        path: ``lerobot``: the dataset folder; ``minari``: the dataset folder, or a dataset id under
            ``$MINARI_DATASETS_PATH`` (required).
        out: the dataset folder written (required).
        overwrite: replace an existing dataset at ``out``.
        task: the task name recorded in the manifest; ``null``: the data's own (``lerobot:<folder>``,
            ``gym:<env id>``, ``minari:<id>``).
        gamma: ``null``: the exported data's, else 0.99.
        chunk_len: ``null``: the exported data's decisions, else 16.
        replan_every: ``null``: the exported data's decisions, else 8.
        shard_episodes: whole episodes per shard of the dataset written.
    """

    format: DataFormat = MISSING
    path: str = MISSING
    out: str = MISSING
    overwrite: bool = False
    task: Optional[str] = None
    gamma: Optional[float] = None
    chunk_len: Optional[int] = None
    replan_every: Optional[int] = None
    shard_episodes: int = 32

    AT_LEAST: ClassVar[dict[str, int]] = {"chunk_len": 1, "replan_every": 1, "shard_episodes": 1}
