"""Task names and configs of the gymnasium-backed families: ``"gym:<id>"``, ``"metaworld:<id>"``."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

GYM = "gym"
PREFIX = GYM + ":"
METAWORLD = "metaworld"


# ----------------------------------------------------------------------------- task names
#: the task families whose tasks are gymnasium envs run by GymTaskEnv: any registered gymnasium id,
#: and Meta-World's Sawyer tasks (rl.envs.metaworld)
FAMILIES = (GYM, METAWORLD)
_ID_EXAMPLE = {GYM: "Pendulum-v1", METAWORLD: "assembly-v3"}
#: the info key a family's envs report success under
SUCCESS_INFO_KEY = {GYM: "is_success", METAWORLD: "success"}


def is_gym_task(name: str) -> bool:
    """Whether ``name`` is a task of a gymnasium-backed family (``"gym:<id>"``, ``"metaworld:<id>"``)."""
    return family_of(name) is not None


def family_of(name: str) -> str | None:
    """The family of a task name (``"gym"``, ``"metaworld"``), or None for the robot tasks."""
    name = str(name)
    for fam in FAMILIES:
        if name == fam or name.startswith(fam + ":"):
            return fam
    return None


def split_task_name(name: str, gym_id: str | None = None) -> str:
    """The task id of ``"gym:<id>"`` / ``"metaworld:<id>"`` (or of the bare family name with ``gym_id``)."""
    fam = family_of(name)
    if fam is None:
        raise ValueError(f"{name!r} is not a gym task name ('gym:<gymnasium id>' or 'metaworld:<task>')")
    prefix = fam + ":"
    if name.startswith(prefix):
        inner = name[len(prefix):]
        if gym_id is not None and gym_id != inner:
            raise ValueError(f"task {name!r} names id {inner!r} but id={gym_id!r} was also given")
        gym_id = inner
    if not gym_id or gym_id == "???":
        ex = _ID_EXAMPLE[fam]
        what = "a gymnasium environment id" if fam == GYM else "a Meta-World task name"
        raise ValueError(f"task {fam!r} needs {what}: task={fam} task.id={ex} "
                         f"(in Python: make_env('{fam}:{ex}') or make_env('{fam}', gym_id='{ex}'))")
    return str(gym_id)


def task_key(task_cfg: Mapping[str, Any]) -> str:
    """The task name a task config stands for: ``"gym:<id>"`` for ``{name: gym, id: <id>}``
    (``"metaworld:<id>"`` for Meta-World), else ``name``."""
    name = str(task_cfg["name"])
    fam = family_of(name)
    if fam is None:
        return name
    return fam + ":" + split_task_name(name, task_cfg.get("id"))


def env_options(task_cfg: Mapping[str, Any]) -> dict[str, Any]:
    """Extra ``make_env`` keyword arguments of a task config (gym tasks: ``max_episode_steps``,
    ``success``; Meta-World: ``max_episode_steps``, ``terminate_on_success``)."""
    if not is_gym_task(str(task_cfg["name"])):
        return {}
    out: dict[str, Any] = {}
    if task_cfg.get("max_episode_steps") is not None:
        out["max_episode_steps"] = int(task_cfg["max_episode_steps"])
    if task_cfg.get("success") not in (None, "auto"):
        out["success"] = str(task_cfg["success"])
    if task_cfg.get("terminate_on_success") is not None:
        out["terminate_on_success"] = bool(task_cfg["terminate_on_success"])
    return out


def family_reward(task: str, shaped_reward: bool) -> bool | None:
    """A task config's ``shaped_reward`` as its env takes it: Meta-World's choice between its dense
    reward and the success reward; ``None`` for gym envs, which keep their own reward (their
    configs' ``shaped_reward`` means nothing)."""
    return bool(shaped_reward) if family_of(task) == METAWORLD else None
