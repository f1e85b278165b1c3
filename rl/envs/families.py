"""The task families by name: each one's config schema, how its config becomes a task, and its naming.

One registration (:mod:`rl.registry`) per family:

* ``robot``: this package's MuJoCo robot tasks (``task=lift_cube``; :data:`ROBOT_TASKS` lists them),
  configured by :class:`~rl.envs.config.RobotTaskConfig` whose ``name`` is the task;
* ``gym``: any gymnasium environment id (``task=gym task.id=Reacher-v5``, key ``"gym:<id>"``);
* ``metaworld``: a Meta-World v3 task (``task=metaworld task.id=assembly-v3``, key ``"metaworld:<id>"``).

A family's ``build(cfg)`` gives the task class the environments are made of (a
:class:`~rl.envs.sim.TaskSim` subclass, or a gymnasium family's :class:`~rl.envs.gym_task.GymTask`);
``prefix`` is what its task keys start with (``None``: the robot tasks, whose key is their name);
``success_key`` the ``info`` key its envs report success under; ``id_example`` an id for an error
message; ``supports_state(task)`` whether its envs save and restore their simulator state (absent:
always); ``robot_type`` (LeRobot's), ``task_camera`` (a camera in the pose contract's frame, which
videos show zoomed) and ``joint_names`` (the SO-101 joint names for 12-wide joint columns). Torch-free and import-free: the schemas and builders are ``"module:attribute"``
references, imported on first use (:mod:`rl.envs.config` and :mod:`rl.envs.gym_names` look the
families up here).
"""

from __future__ import annotations

from rl.registry import Part, Registry

TASK_FAMILIES = Registry("task family", group="task")
#: the robot tasks by name: their simulator classes (``rl.envs.<module>:<class>``)
ROBOT_TASKS = Registry("robot task")

ROBOT_TASKS.register("reach", build="rl.envs.reach:ReachSim")
ROBOT_TASKS.register("lift_cube", build="rl.envs.lift_cube:LiftCubeSim")
ROBOT_TASKS.register("fold_towel", build="rl.envs.fold_towel:FoldTowelSim")

TASK_FAMILIES.register(
    "robot",
    config="rl.envs.config:RobotTaskConfig",
    build="rl.envs.registry:robot_task",
    prefix=None,
    option=False,  # its tasks are the options: task=lift_cube
    robot_type="dual_so101_sim",
    task_camera=True,
    joint_names=True,
)
TASK_FAMILIES.register(
    "gym",
    config="rl.envs.config:GymTaskConfig",
    build="rl.envs.registry:gym_family_task",
    prefix="gym",
    supports_state="rl.envs.gym_task:task_supports_state",
    success_key="is_success",
    id_example="Pendulum-v1",
    id_what="a gymnasium environment id",
)
TASK_FAMILIES.register(
    "metaworld",
    config="rl.envs.config:MetaWorldTaskConfig",
    build="rl.envs.registry:gym_family_task",
    prefix="metaworld",
    supports_state="rl.envs.gym_task:task_supports_state",
    success_key="success",
    id_example="assembly-v3",
    id_what="a Meta-World task name",
)


def prefixed_families() -> list[Part]:
    """The families whose task keys carry a prefix (``gym:``, ``metaworld:``): gymnasium-backed ones."""
    return [p for p in TASK_FAMILIES if p.extra("prefix") is not None]


def family_part(task_name: str) -> Part:
    """The family a task name (``lift_cube``, ``gym``, ``"metaworld:assembly-v3"``) belongs to."""
    name = str(task_name)
    for part in prefixed_families():
        prefix = part.extra("prefix")
        if name == prefix or name.startswith(prefix + ":"):
            return part
    return TASK_FAMILIES.get("robot")
