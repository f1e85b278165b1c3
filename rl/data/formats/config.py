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
    """LeRobot v3.0 options of ``rerank-export format=lerobot`` (:mod:`rl.data.formats.lerobot`)."""

    fps: Optional[int] = None  # null: the task's control rate (robot tasks 30 Hz; gym: the env's render_fps)
    robot_type: Optional[str] = None  # null: dual_so101_sim for the robot tasks, none for gym tasks
    task: Optional[str] = None  # the task string of meta/tasks.parquet; null: the dataset's task name
    data_files_size_in_mb: float = 100  # LeRobot's default; a new data file past this many MB of columns
    chunks_size: int = 1000

    AT_LEAST: ClassVar[dict[str, int]] = {"fps": 1, "chunks_size": 1}


@dataclass
class MinariExportConfig:
    """Minari options of ``rerank-export format=minari`` (:mod:`rl.data.formats.minari`)."""

    dataset_id: Optional[str] = None  # null: chunk-rerank/<dataset folder name>-v0
    data_format: MinariDataFormat = MinariDataFormat.arrow
    author: Optional[str] = None
    author_email: Optional[str] = None
    code_permalink: Optional[str] = None
    description: Optional[str] = None


@dataclass
class ExportConfig:
    dataset: str = MISSING
    format: DataFormat = MISSING
    out: Optional[str] = None  # lerobot: the dataset folder; minari: the datasets root (null: Minari's own)
    overwrite: bool = False
    side_data: bool = True
    lerobot: LeRobotExportConfig = field(default_factory=LeRobotExportConfig)
    minari: MinariExportConfig = field(default_factory=MinariExportConfig)


@dataclass
class ImportConfig:
    format: DataFormat = MISSING
    path: str = MISSING  # lerobot: the dataset folder; minari: the dataset folder or a dataset id
    out: str = MISSING
    overwrite: bool = False
    task: Optional[str] = None
    gamma: Optional[float] = None
    chunk_len: Optional[int] = None
    replan_every: Optional[int] = None
    shard_episodes: int = 32

    AT_LEAST: ClassVar[dict[str, int]] = {"chunk_len": 1, "replan_every": 1, "shard_episodes": 1}
