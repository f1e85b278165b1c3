"""The task configs (``configs/task/*.yaml``): a robot task, any gymnasium env, a Meta-World task.

Torch-free: composing and checking a command's config (:mod:`rl.cli`) must not load the stack.
:func:`task_schema` names the schema a task config's ``name`` selects; :func:`task_config` types a
recorded one (a manifest's ``task_config``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, ClassVar, Optional, Union

from omegaconf import MISSING

from rl.config import typed
from rl.envs.gym_names import GYM, METAWORLD, family_of, split_task_name
from rl.frames import ChunkFrame



class VariantSet(StrEnum):
    seen = "seen"
    unseen = "unseen"


class GymSuccess(StrEnum):
    auto = "auto"
    info = "info"
    terminated = "terminated"
    none = "none"


@dataclass
class RobotTaskConfig:
    """A MuJoCo task of :mod:`rl.envs` (``configs/task/<name>.yaml``).

    ``chunk_frame`` / ``object_block``: the frame in which this task's chunk positions are
    learnable, used by critics and learned policies whose own setting is ``null``.
    """

    name: str = MISSING
    shaped_reward: bool = False
    chunk_frame: Optional[ChunkFrame] = None
    object_block: Optional[str] = None


@dataclass
class GymTaskConfig:
    """Any gymnasium environment (``configs/task/gym.yaml``, :mod:`rl.envs.gym_env`)."""

    name: str = "gym"
    id: str = MISSING
    max_episode_steps: Optional[int] = None
    success: GymSuccess = GymSuccess.auto
    shaped_reward: bool = False

    AT_LEAST: ClassVar[dict[str, int]] = {"max_episode_steps": 1}


@dataclass
class MetaWorldTaskConfig:
    """A Meta-World v3 task (``configs/task/metaworld.yaml``, :mod:`rl.envs.metaworld`): seen goals are
    MT1's training goals, unseen goals a second set drawn as ML1 draws its test goals."""

    name: str = "metaworld"
    id: str = MISSING
    max_episode_steps: Optional[int] = None  # null: Meta-World's 500
    terminate_on_success: bool = True
    shaped_reward: bool = False

    AT_LEAST: ClassVar[dict[str, int]] = {"max_episode_steps": 1}


TaskConfig = Union[RobotTaskConfig, GymTaskConfig, MetaWorldTaskConfig]


def task_schema(name: str) -> type:
    """The schema of a task config by its ``name``: a gymnasium-backed family's (``gym``,
    ``metaworld``), else a robot task's."""
    return {GYM: GymTaskConfig, METAWORLD: MetaWorldTaskConfig}.get(family_of(str(name)) or "", RobotTaskConfig)


def task_config(value: Any) -> TaskConfig:
    """A task config as its schema's instance (one given as a mapping is typed by its ``name``)."""
    if isinstance(value, (RobotTaskConfig, GymTaskConfig, MetaWorldTaskConfig)):
        return value
    if not isinstance(value, Mapping) or "name" not in value:
        raise ValueError(f"a task config needs a 'name' (a task, gym or metaworld), got {value!r}")
    name = str(value["name"])
    if family_of(name) is not None:  # the id, also of a recorded {name: "gym:<id>"}; none: split_task_name's one-line error
        value = {**value, "id": split_task_name(name, value.get("id"))}
    return typed(task_schema(name), value)


def task_key(task_cfg: Any) -> str:
    """The task name a task config stands for: ``"gym:<id>"`` for ``{name: gym, id: <id>}``
    (``"metaworld:<id>"`` for Meta-World), else ``name``."""
    task = task_config(task_cfg)
    fam = family_of(task.name)
    if fam is None:
        return str(task.name)
    return fam + ":" + split_task_name(task.name, task.id)  # type: ignore[union-attr]


def env_options(task_cfg: Any) -> dict[str, Any]:
    """Extra ``make_env`` keyword arguments of a task config (gym tasks: ``max_episode_steps``,
    ``success``; Meta-World: ``max_episode_steps``, ``terminate_on_success``)."""
    task = task_config(task_cfg)
    out: dict[str, Any] = {}
    if isinstance(task, RobotTaskConfig):
        return out
    if task.max_episode_steps is not None:
        out["max_episode_steps"] = int(task.max_episode_steps)
    if isinstance(task, GymTaskConfig) and task.success != GymSuccess.auto:
        out["success"] = str(task.success)
    if isinstance(task, MetaWorldTaskConfig):
        out["terminate_on_success"] = bool(task.terminate_on_success)
    return out
