"""Meta-World's Sawyer tasks as a task family: ``task=metaworld task.id=assembly-v3``.

A Meta-World task is a gymnasium ``MujocoEnv`` (:class:`metaworld.sawyer_xyz_env.SawyerXYZEnv`)
whose goal, object and hand positions at reset come from a *task* (a frozen ``rand_vec``). It
runs in :class:`~rl.envs.gym_env.GymTaskEnv` like any gymnasium env, with what differs here:

* **Variants are Meta-World goals.** ``seen`` is MT1's 50 training goals of the task
  (``metaworld.MT1(id, seed=GOAL_SEED)``, ids 0-49); ``unseen`` is 50 goals drawn the way ML1
  draws its test goals (the same generator with ``seed + 1``), with MT1's observable goal
  (ids 50-99). The two sets share no goal (checked when they are built). Critics trained on
  ``seen`` episodes never see an evaluation goal. A reset with variant ``v`` calls
  ``set_task`` with that goal; the start then is deterministic (Meta-World ignores the reset
  seed), so episodes of one goal differ only by the policy's noise.
* **Success** is ``info["success"]`` (Meta-World's own rule), and by default an episode ends at
  its first success (``terminate_on_success``; Meta-World itself runs on to ``max_path_length``,
  but after a success nothing is left to measure). Episodes last at most ``max_episode_steps``
  (default Meta-World's 500).
* **Simulator state** adds Meta-World's bookkeeping to the MuJoCo state: the goal id, the
  step counter ``curr_path_length``, the frame-stacked previous observation ``_prev_obs`` and
  the last stable observation (:data:`EXTRA_STATE`). A restore into a slot that holds another
  goal first resets it to the saved goal.
* **MuJoCo 4.** Meta-World 3.1.1 pins MuJoCo 3.3.0; on MuJoCo 4 its ``reset_mocap_welds`` writes
  11 values into weld rows MuJoCo 4 widened to 12 (the 12th is new; the first 11 keep their
  meaning). :func:`require_metaworld` replaces that method with one that writes the first 11.
"""

from __future__ import annotations

import functools
import warnings
from typing import Any

import numpy as np

from rl.envs.sim import Variant

#: the seed of the seen goal set (MT1's training goals); unseen goals use GOAL_SEED + 1, as ML1's test goals do
GOAL_SEED = 0
N_GOALS = 50  # per set: Meta-World's _N_GOALS
#: Meta-World's episode length (SawyerXYZEnv.max_path_length)
MAX_PATH_LENGTH = 500
#: the Meta-World bookkeeping a saved state holds after the MuJoCo state, in order
EXTRA_STATE = (
    ("goal", "1: the variant id (0-49 seen, 50-99 unseen)"),
    ("curr_path_length", "1: Meta-World's step counter"),
    ("did_see_sim_exception", "1: whether the physics went unstable this episode"),
    ("prev_obs", "18: the previous frame of the frame-stacked observation"),
    ("last_stable_obs", "39: the last observation before any instability"),
)
_PREV, _OBS = 18, 39
INSTALL_HINT = (
    "task=metaworld needs Meta-World: pip install 'chunk-rerank[metaworld]' (it brings MuJoCo 3.3), "
    "or on MuJoCo 4: pip install --no-deps metaworld==3.1.1"
)


def require_metaworld() -> Any:
    """The ``metaworld`` module, made to work on this MuJoCo; a ``ValueError`` saying how to install it."""
    import logging

    logging.getLogger("OpenGL.acceleratesupport").setLevel(logging.WARNING)  # an INFO line at every import
    try:
        import metaworld
        import metaworld.sawyer_xyz_env as sawyer
    except ImportError as e:
        raise ValueError(f"{INSTALL_HINT} ({e})") from e
    if not getattr(sawyer.SawyerMocapBase, "_rerank_weld_fix", False):
        sawyer.SawyerMocapBase.reset_mocap_welds = _reset_mocap_welds  # MuJoCo 4 only needs it; right on both
        sawyer.SawyerMocapBase._rerank_weld_fix = True
    return metaworld


def _reset_mocap_welds(self) -> None:
    """Meta-World's weld reset, writing the 11 values its MuJoCo 3 rows hold into the first 11 of a
    row (MuJoCo 4's weld rows have 12)."""
    import mujoco

    if self.model.nmocap > 0 and self.model.eq_data is not None:
        for i in range(self.model.eq_data.shape[0]):
            if int(self.model.eq_type[i]) == int(mujoco.mjtEq.mjEQ_WELD):
                self.model.eq_data[i, :11] = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 5.0]


def task_names() -> list[str]:
    """Every Meta-World v3 task id (``assembly-v3``, ``pick-place-v3``, ...)."""
    mw = require_metaworld()
    return sorted(mw.env_dict.ALL_V3_ENVIRONMENTS)


def check_task_id(task_id: str) -> str:
    """``task_id`` if Meta-World has it, else a ``ValueError`` with the closest names."""
    from rl.suggest import did_you_mean

    names = task_names()
    if task_id not in names:
        hint = did_you_mean(str(task_id), names)
        raise ValueError(
            f"unknown Meta-World task {task_id!r}; the {len(names)} v3 tasks include "
            f"{', '.join(names[:3])}, ... (metaworld.env_dict.ALL_V3_ENVIRONMENTS)" + (f": {hint}" if hint else "")
        )
    return task_id


@functools.lru_cache(maxsize=16)
def goal_sets(task_id: str) -> dict[str, list[Any]]:
    """The seen and unseen goals (Meta-World ``Task`` objects) of a task, 50 each (see the module doc)."""
    mw = require_metaworld()
    check_task_id(task_id)
    seen = list(mw.MT1(task_id, seed=GOAL_SEED).train_tasks)
    unseen = list(mw.MT1(task_id, seed=GOAL_SEED + 1).train_tasks)
    rv = lambda task: np.asarray(_task_data(task)["rand_vec"])  # noqa: E731
    seen_vecs = {rv(t).tobytes() for t in seen}
    if any(rv(t).tobytes() in seen_vecs for t in unseen):
        raise RuntimeError(f"Meta-World {task_id}: the unseen goal set shares a goal with the seen one")
    return {"seen": seen, "unseen": unseen}


def _task_data(task: Any) -> dict:
    import pickle

    return pickle.loads(task.data)


def variants(task_id: str, split: str) -> list[Variant]:
    if split not in ("seen", "unseen"):
        raise ValueError(f"variant set must be 'seen' or 'unseen', got {split!r}")
    offset = 0 if split == "seen" else N_GOALS
    return [Variant(offset + i, split) for i in range(N_GOALS)]


def variant_by_id(vid: int) -> Variant:
    vid = int(vid)
    if not 0 <= vid < 2 * N_GOALS:
        raise ValueError(f"Meta-World goals have ids 0-{2 * N_GOALS - 1} (0-49 seen, 50-99 unseen), got {vid}")
    return Variant(vid, "seen" if vid < N_GOALS else "unseen")


def goal_task(task_id: str, vid: int) -> Any:
    """The Meta-World ``Task`` of goal ``vid``."""
    v = variant_by_id(vid)
    return goal_sets(task_id)[v.split][v.id % N_GOALS]


def make_env(task_id: str, render_mode: str | None = None, width: int = 480, height: int = 480) -> Any:
    """A bare Meta-World env of ``task_id`` (goal 0 set, so it can be reset), as MT1 builds it."""
    mw = require_metaworld()
    check_task_id(task_id)
    cls = mw.env_dict.ALL_V3_ENVIRONMENTS[task_id]
    kwargs = {} if render_mode is None else {"render_mode": render_mode, "width": width, "height": height}
    env = cls(**kwargs)
    env.set_task(goal_task(task_id, 0))
    env._rerank_goal = 0
    return env


def set_goal(env: Any, task_id: str, vid: int) -> None:
    """Give a Meta-World env goal ``vid`` (takes effect at its next reset)."""
    env.set_task(goal_task(task_id, vid))
    env._rerank_goal = int(vid)


def clear_history(env: Any) -> None:
    """Forget what a reset leaves over from the slot's previous episode: Meta-World keeps the last
    episode's ``_last_stable_obs`` (read only after a simulation error), which would make the state
    of a start, and its digest, depend on what the slot ran before."""
    env._last_stable_obs = None
    env._did_see_sim_exception = False


def extra_state(env: Any) -> np.ndarray:
    """Meta-World's bookkeeping of a running episode (:data:`EXTRA_STATE`), float64."""
    last = env._last_stable_obs
    last = np.zeros(_OBS) if last is None else np.asarray(last, dtype=np.float64).reshape(-1)
    return np.concatenate(
        [
            [float(env._rerank_goal), float(env.curr_path_length), float(env._did_see_sim_exception)],
            np.asarray(env._prev_obs, dtype=np.float64).reshape(-1),
            last,
        ]
    )


EXTRA_SIZE = 3 + _PREV + _OBS


def set_extra_state(env: Any, extra: np.ndarray) -> None:
    """Put back what :func:`extra_state` saved (the goal must already be the saved one)."""
    extra = np.asarray(extra, dtype=np.float64)
    if extra.shape != (EXTRA_SIZE,):
        raise ValueError(f"Meta-World bookkeeping is {EXTRA_SIZE} values, got shape {extra.shape}")
    if int(extra[0]) != int(env._rerank_goal):
        raise ValueError(f"the saved state is of goal {int(extra[0])} but the env holds goal {env._rerank_goal}")
    env.curr_path_length = int(extra[1])
    env._did_see_sim_exception = bool(extra[2])
    env._prev_obs = extra[3 : 3 + _PREV].copy()
    env._last_stable_obs = extra[3 + _PREV :].copy()


class GoalBookkeeping:
    """What a :class:`~rl.envs.gym_env.GymTaskEnv` slot of a Meta-World task does beyond a gymnasium
    env: a reset first sets the requested goal and then forgets the previous episode; a saved state
    ends with :data:`EXTRA_STATE` (``size`` values), and a restore into a slot holding another goal
    (or never reset) first resets it to the saved goal. ``mj`` is the slot's
    :class:`~rl.envs.gym_state._MujocoSlot`."""

    size = EXTRA_SIZE

    def __init__(self, task_id: str) -> None:
        self.task_id = task_id

    def before_reset(self, mj: Any, vid: int) -> None:
        set_goal(mj.sim, self.task_id, vid)

    def after_reset(self, mj: Any) -> None:
        clear_history(mj.sim)

    def state(self, mj: Any) -> np.ndarray:
        return extra_state(mj.sim)

    def enter(self, mj: Any, slot: Any, extra: np.ndarray) -> int:
        """Make the slot hold the saved goal (what the state vector does not hold: the goal site, the
        initial positions, come from the goal's reset); returns the goal."""
        goal = int(extra[0])
        if goal != getattr(mj.sim, "_rerank_goal", None) or mj.time_limit._elapsed_steps is None:
            set_goal(mj.sim, self.task_id, goal)
            slot.reset()
        return goal

    def restore(self, mj: Any, extra: np.ndarray) -> None:
        set_extra_state(mj.sim, extra)


def expert(task_id: str) -> Any:
    """Meta-World's scripted expert of ``task_id`` (``metaworld.policies.ENV_POLICY_MAP``): ``get_action(obs)``."""
    require_metaworld()
    from metaworld.policies import ENV_POLICY_MAP

    check_task_id(task_id)
    if task_id not in ENV_POLICY_MAP:
        raise ValueError(f"Meta-World has no scripted expert for {task_id!r}")
    with warnings.catch_warnings():  # "Constant(s) may be too high": its gains are clipped, by design
        warnings.simplefilter("ignore", UserWarning)
        return ENV_POLICY_MAP[task_id]()
