"""Task names to task classes, with an error that lists the valid names."""

from __future__ import annotations

from rl.envs.fold_towel import FoldTowelSim
from rl.envs.config import GymTaskConfig, MetaWorldTaskConfig, RobotTaskConfig, task_config
from rl.envs.gym_names import family_of, family_reward, is_gym_task, split_task_name
from rl.envs.gym_task import gym_task
from rl.envs.lift_cube import LiftCubeSim
from rl.envs.reach import ReachSim
from rl.envs.sim import TaskSim

TASKS: dict[str, type[TaskSim]] = {"reach": ReachSim, "lift_cube": LiftCubeSim, "fold_towel": FoldTowelSim}


def task_from_config(task_cfg) -> type[TaskSim]:
    """The task a task config (typed, or a recorded mapping) names, with its options (a gym task's
    ``max_episode_steps`` and ``success`` rule); what :func:`task_class` gives for the bare name otherwise."""
    task = task_config(task_cfg)
    name = str(task.name)
    if isinstance(task, RobotTaskConfig):
        return task_class(name)
    success = str(task.success) if isinstance(task, GymTaskConfig) else "auto"  # Meta-World: its info["success"]
    terminate = bool(task.terminate_on_success) if isinstance(task, MetaWorldTaskConfig) else None
    max_steps = None if task.max_episode_steps is None else int(task.max_episode_steps)
    return gym_task(split_task_name(name, task.id), max_steps, success, family_of(name), terminate,  # type: ignore[return-value]
                    family_reward(name, bool(task.shaped_reward)))


def task_class(name: str) -> type[TaskSim]:
    if is_gym_task(name):  # any gymnasium id or Meta-World task, as rl.envs.gym_env.GymTask
        return gym_task(split_task_name(name), family=family_of(name))  # type: ignore[return-value]
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; valid tasks: {sorted(TASKS)} (or 'gym:<gymnasium id>', 'metaworld:<task>')")
    return TASKS[name]


def replay_sim(task: str):
    """A simulator of ``task`` that an episode replay steps and a renderer draws: a robot task's
    :class:`~rl.envs.sim.TaskSim`, or one slot of a MuJoCo-backed gym-family env."""
    if is_gym_task(task):
        from rl.envs.gym_env import GymReplaySim

        return GymReplaySim(task)
    return task_class(task)()
