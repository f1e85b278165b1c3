"""Task names of the gymnasium-backed families: ``"gym:<id>"``, ``"metaworld:<id>"`` (their configs: :mod:`rl.envs.config`)."""

from __future__ import annotations


GYM = "gym"
PREFIX = GYM + ":"
METAWORLD = "metaworld"


# ----------------------------------------------------------------------------- task names
def families() -> tuple[str, ...]:
    """The task families whose tasks are gymnasium envs run by GymTaskEnv (any registered gymnasium
    id, Meta-World's Sawyer tasks, ...): the prefixed ones of :data:`rl.envs.families.TASK_FAMILIES`."""
    from rl.envs.families import prefixed_families

    return tuple(p.extra("prefix") for p in prefixed_families())


def success_info_key(family: str) -> str:
    """The ``info`` key a family's envs report success under (``is_success``; Meta-World: ``success``)."""
    from rl.envs.families import TASK_FAMILIES

    return str(TASK_FAMILIES.get(family).extra("success_key"))


def is_gym_task(name: str) -> bool:
    """Whether ``name`` is a task of a gymnasium-backed family (``"gym:<id>"``, ``"metaworld:<id>"``)."""
    return family_of(name) is not None


def family_of(name: str) -> str | None:
    """The family of a task name (``"gym"``, ``"metaworld"``), or None for the robot tasks
    (:func:`rl.envs.families.family_part`'s prefix)."""
    from rl.envs.families import family_part

    return family_part(name).extra("prefix")


def split_task_name(name: str, gym_id: str | None = None) -> str:
    """The task id of ``"gym:<id>"`` / ``"metaworld:<id>"`` (or of the bare family name with ``gym_id``)."""
    fam = family_of(name)
    if fam is None:
        raise ValueError(f"{name!r} is not a gym task name ('gym:<gymnasium id>' or 'metaworld:<task>')")
    prefix = fam + ":"
    if name.startswith(prefix):
        inner = name[len(prefix) :]
        if gym_id is not None and gym_id != inner:
            raise ValueError(f"task {name!r} names id {inner!r} but id={gym_id!r} was also given")
        gym_id = inner
    if not gym_id or gym_id == "???":
        from rl.envs.families import TASK_FAMILIES

        part = TASK_FAMILIES.get(fam)
        ex, what = part.extra("id_example"), part.extra("id_what")
        raise ValueError(
            f"task {fam!r} needs {what}: task={fam} task.id={ex} "
            f"(in Python: make_env('{fam}:{ex}') or make_env('{fam}', gym_id='{ex}'))"
        )
    return str(gym_id)


def family_reward(task: str, shaped_reward: bool) -> bool | None:
    """A task config's ``shaped_reward`` as its env takes it: Meta-World's choice between its dense
    reward and the success reward; ``None`` for gym envs, which keep their own reward (their
    configs' ``shaped_reward`` means nothing)."""
    return bool(shaped_reward) if family_of(task) == METAWORLD else None
