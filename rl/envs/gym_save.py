"""A MuJoCo slot's simulator state read into its vector and written back (:data:`~rl.envs.gym_state.STATE_LAYOUT`):
the work of :meth:`rl.envs.gym_env.GymTaskEnv.get_state` and ``set_state``, apart from the env's own bookkeeping."""

from __future__ import annotations

import numpy as np

from rl.envs.gym_state import _mj_spec, _MujocoSlot
from rl.envs.sim import restore_physics


def read_state(mj: _MujocoSlot, elapsed: int, obs: np.ndarray, extra: np.ndarray) -> np.ndarray:
    """The slot's state vector: the step count, the physics, the body positions, ``obs`` and the family's ``extra``."""
    import mujoco

    model, data = mj.sim.model, mj.sim.data
    physics = np.empty(mj.n_physics, dtype=np.float64)
    mujoco.mj_getState(model, data, physics, _mj_spec())
    return np.concatenate([np.array([float(elapsed)]), physics, data.xpos.ravel(), data.xipos.ravel(), obs, extra])


def check_state(state: np.ndarray, want: int, gym_id: str) -> None:
    """Refuse, before anything is restored, a vector that no ``get_state`` of ``gym_id`` returned."""
    if state.ndim != 1 or state.size != want:
        raise ValueError(
            f"a {gym_id} simulator state is a vector of {want} values, got shape {tuple(state.shape)}: "
            f"pass one that get_state of a {gym_id} env returned"
        )
    if not np.isfinite(state).all():
        raise ValueError(f"the {gym_id} simulator state contains NaN or inf; pass one that get_state returned")
    elapsed = state[0]
    if elapsed < 0 or elapsed != np.floor(elapsed):
        raise ValueError(
            f"the {gym_id} simulator state's first value (the elapsed step count) must be a whole number >= 0, got {elapsed}"
        )


def split_state(mj: _MujocoSlot, state: np.ndarray, extra_size: int) -> tuple[np.ndarray, ...]:
    """A checked vector's parts in :data:`~rl.envs.gym_state.STATE_LAYOUT` order: elapsed, physics, xpos,
    xipos, observation, then the family's ``extra_size`` values."""
    n_body3 = 3 * mj.n_body
    body, extra = np.split(state[1:], [state.size - 1 - extra_size])
    physics, rest = np.split(body, [mj.n_physics])
    xpos, xipos, obs = np.split(rest, [n_body3, 2 * n_body3])
    return state[0], physics, xpos, xipos, obs, extra


def write_state(mj: _MujocoSlot, elapsed: int, physics: np.ndarray, xpos: np.ndarray, xipos: np.ndarray) -> None:
    """Put the slot's physics, kinematics and time-limit count back, as a step would have left them."""
    import mujoco

    model, data = mj.sim.model, mj.sim.data
    restore_physics(model, data, physics, _mj_spec())
    mujoco.mj_rnePostConstraint(model, data)  # as after a step (cfrc_ext, which Ant observes)
    # A step leaves the kinematics of its last substep's start, which some envs read before
    # stepping again: put back the saved ones so the next reward is the one it would have been.
    data.xpos[:] = xpos.reshape(mj.n_body, 3)
    data.xipos[:] = xipos.reshape(mj.n_body, 3)
    mj.time_limit._elapsed_steps = int(elapsed)
    for wrapper in mj.wrappers:  # a restored state counts as a reset (OrderEnforcing)
        if hasattr(wrapper, "_has_reset"):
            wrapper._has_reset = True
