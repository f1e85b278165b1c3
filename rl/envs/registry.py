"""Task names to task classes, with an error that lists the valid names (the families and robot
tasks are registered in :mod:`rl.envs.families`)."""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Any

from rl.envs.config import GymTaskConfig, MetaWorldTaskConfig, RobotTaskConfig, task_config
from rl.envs.families import ROBOT_TASKS, family_part, prefixed_families
from rl.envs.gym_names import family_of, family_reward, is_gym_task, split_task_name
from rl.envs.gym_task import gym_task
from rl.envs.sim import TaskSim
from rl.registry import resolve


class _RobotTasks(Mapping):
    """The robot tasks by name as a read-only mapping to their classes (``TASKS["lift_cube"]``), read
    from :data:`rl.envs.families.ROBOT_TASKS`, where a task is registered."""

    def __getitem__(self, name: str) -> type[TaskSim]:
        if name not in ROBOT_TASKS:
            raise KeyError(name)
        return ROBOT_TASKS.get(name).target()

    def __iter__(self) -> Iterator[str]:
        return iter(ROBOT_TASKS.names())

    def __len__(self) -> int:
        return len(ROBOT_TASKS.names())


TASKS = _RobotTasks()


def task_from_config(task_cfg) -> type[TaskSim]:
    """The task a task config (typed, or a recorded mapping) names, with its options (a gym task's
    ``max_episode_steps`` and ``success`` rule), built by its family (:data:`rl.envs.families.TASK_FAMILIES`)."""
    task = task_config(task_cfg)
    return family_part(str(task.name)).build(task)


def task_class(name: str) -> type[TaskSim]:
    """The task class of a task name: a robot task's, or a gym-family task's with its defaults."""
    if is_gym_task(name):  # any gymnasium id or Meta-World task, as rl.envs.gym_env.GymTask
        return gym_task(split_task_name(name), family=family_of(name))  # type: ignore[return-value]
    return robot_task(RobotTaskConfig(name=name))


def robot_task(cfg: RobotTaskConfig) -> Any:
    """The robot task class ``cfg.name`` names; an unknown one lists the tasks there are."""
    name = str(cfg.name)
    if name not in ROBOT_TASKS:
        families = ", ".join(f"'{p.extra('prefix')}:<{p.extra('id_what')}>'" for p in prefixed_families())
        raise ValueError(f"unknown task {name!r}; valid tasks: {sorted(ROBOT_TASKS.names())} (or {families})")
    return ROBOT_TASKS.get(name).target()


def gym_family_task(cfg: GymTaskConfig | MetaWorldTaskConfig) -> Any:
    """The :class:`~rl.envs.gym_task.GymTask` of a gym or Meta-World task config, with its options."""
    name = str(cfg.name)
    success = str(cfg.success) if isinstance(cfg, GymTaskConfig) else "auto"  # Meta-World: its info["success"]
    terminate = bool(cfg.terminate_on_success) if isinstance(cfg, MetaWorldTaskConfig) else None
    max_steps = None if cfg.max_episode_steps is None else int(cfg.max_episode_steps)
    return gym_task(
        split_task_name(name, cfg.id),
        max_steps,
        success,
        family_of(name),
        terminate,
        family_reward(name, bool(cfg.shaped_reward)),
    )


def supports_state(task: str) -> bool:
    """Whether envs of the task ``task`` (a task key) save and restore their simulator state (the
    robot tasks always; a gymnasium family's MuJoCo envs)."""
    check = family_part(task).extra("supports_state")
    return True if check is None else bool(resolve(check)(task))


def replay_sim(task: str):
    """A simulator of ``task`` that an episode replay steps and a renderer draws: a robot task's
    :class:`~rl.envs.sim.TaskSim`, or one slot of a MuJoCo-backed gym-family env."""
    if is_gym_task(task):
        from rl.envs.gym_env import GymReplaySim

        return GymReplaySim(task)
    return task_class(task)()
