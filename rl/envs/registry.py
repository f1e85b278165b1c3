"""Task names to task classes, with an error that lists the valid names."""

from __future__ import annotations

from rl.envs.lift_cube import LiftCubeSim
from rl.envs.reach import ReachSim
from rl.envs.sim import TaskSim

TASKS: dict[str, type[TaskSim]] = {"reach": ReachSim, "lift_cube": LiftCubeSim}

try:  # fold_towel pulls in the flex cloth; registered when its module is present
    from rl.envs.fold_towel import FoldTowelSim

    TASKS["fold_towel"] = FoldTowelSim
    import rl.policies.scripted_fold  # noqa: F401  (registers its scripted policy)
except ImportError:  # pragma: no cover
    pass


def task_class(name: str) -> type[TaskSim]:
    if name == "gym" or name.startswith("gym:"):  # any gymnasium id, as rl.envs.gym_env.GymTask
        from rl.envs.gym_env import gym_task, split_task_name

        return gym_task(split_task_name(name))  # type: ignore[return-value]
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; valid tasks: {sorted(TASKS)} (or 'gym:<gymnasium id>')")
    return TASKS[name]
