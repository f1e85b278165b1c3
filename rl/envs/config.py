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
from rl.envs.gym_names import family_of, split_task_name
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

    Attributes:
        name: the task (``lift_cube``, ``reach``, ``fold_towel``, ...): each task's YAML sets it.
        shaped_reward: add the task's shaping term to the success reward at every step.
        chunk_frame, object_block: the frame in which this task's chunk positions are learnable
            (``absolute``, ``relative`` to the current tool positions, or ``object``: relative to
            the object whose state block is ``object_block``), used by critics and learned
            policies whose own setting is ``null``.
    """

    name: str = MISSING
    shaped_reward: bool = False
    chunk_frame: Optional[ChunkFrame] = None
    object_block: Optional[str] = None


@dataclass
class GymTaskConfig:
    """Any gymnasium environment (``configs/task/gym.yaml``, :mod:`rl.envs.gym_env`).

    Attributes:
        name: ``gym`` (datasets and critics record the task as ``gym:<id>``).
        id: a gymnasium id, e.g. ``Pendulum-v1``, or ``module:Id`` for another package's envs (required).
        max_episode_steps: ``null``: the env's own ``TimeLimit`` (required when it has none).
        success: ``auto``: ``info["is_success"]`` when the env reports it, else no success signal
            (arms are judged by return); ``terminated``: reaching a terminal state before the time
            limit (goal-reaching envs only); ``info``: ``info["is_success"]``, required; ``none``:
            no success signal (:mod:`rl.envs.gym_env`).
        shaped_reward: meaningless for gym envs, which keep their own reward.
    """

    name: str = "gym"
    id: str = MISSING
    max_episode_steps: Optional[int] = None
    success: GymSuccess = GymSuccess.auto
    shaped_reward: bool = False

    AT_LEAST: ClassVar[dict[str, int]] = {"max_episode_steps": 1}


@dataclass
class MetaWorldTaskConfig:
    """A Meta-World v3 task (``configs/task/metaworld.yaml``, :mod:`rl.envs.metaworld`): seen goals are
    MT1's training goals, unseen goals a second set drawn as ML1 draws its test goals.

    Attributes:
        name: ``metaworld`` (recorded as ``metaworld:<id>``).
        id: any Meta-World v3 task: ``assembly-v3``, ``pick-place-v3``, ``door-open-v3``, ... (required).
        max_episode_steps: ``null``: Meta-World's 500.
        terminate_on_success: end an episode at its first success (Meta-World itself runs on).
        shaped_reward: Meta-World's dense reward instead of the success reward.
    """

    name: str = "metaworld"
    id: str = MISSING
    max_episode_steps: Optional[int] = None
    terminate_on_success: bool = True
    shaped_reward: bool = False

    AT_LEAST: ClassVar[dict[str, int]] = {"max_episode_steps": 1}


TaskConfig = Union[RobotTaskConfig, GymTaskConfig, MetaWorldTaskConfig]


def task_schema(name: str) -> type:
    """The schema of a task config by its ``name``: its family's (:data:`rl.envs.families.TASK_FAMILIES`:
    ``gym``, ``metaworld``, else a robot task's)."""
    from rl.envs.families import family_part

    return family_part(str(name)).config


def task_config(value: Any) -> TaskConfig:
    """A task config as its schema's instance (one given as a mapping is typed by its ``name``)."""
    from rl.envs.families import TASK_FAMILIES

    if isinstance(value, tuple(p.config for p in TASK_FAMILIES)):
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
