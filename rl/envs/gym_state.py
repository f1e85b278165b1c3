"""What a saved simulator state of a gymnasium ``MujocoEnv`` slot holds, and the parts it touches."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from torchrl.envs import GymEnv

#: MuJoCo's state spec saved by get_state: FULLPHYSICS plus controls, applied forces and the solver's
#: warm start (without the warm start, contact-rich envs such as Hopper drift after a restore)
MJ_STATE_SPEC_NAME = "mjSTATE_INTEGRATION"
#: the parts of a GymTaskEnv simulator state vector, in order (sizes depend on the model)
STATE_LAYOUT = (
    ("elapsed_steps", "1: the TimeLimit wrapper's step count"),
    ("physics", "mj_stateSize(model, mjSTATE_INTEGRATION): mj_getState"),
    ("xpos", "3 * nbody: body positions of the last forward pass (Ant reads them before stepping)"),
    ("xipos", "3 * nbody: body centres of mass of the last forward pass (Humanoid reads them before stepping)"),
    ("observation", "S: the observation the last step or reset reported"),
)


def _mj_spec() -> int:
    import mujoco

    return int(getattr(mujoco.mjtState, MJ_STATE_SPEC_NAME))


def _wrapper_chain(env: Any) -> list[Any]:
    """A gymnasium env and every env it wraps (``.env`` links), outermost first."""
    chain = [env]
    while getattr(chain[-1], "env", None) is not None and len(chain) < 64:
        chain.append(chain[-1].env)
    return chain


def _is_mujoco_env(env: Any) -> bool:
    """Whether ``env`` (an unwrapped gymnasium env) is a gymnasium ``MujocoEnv`` with MuJoCo model and data."""
    try:
        import mujoco
        from gymnasium.envs.mujoco.mujoco_env import MujocoEnv
    except ImportError:  # gymnasium without its mujoco extra
        return False
    return (
        isinstance(env, MujocoEnv)
        and isinstance(getattr(env, "model", None), mujoco.MjModel)
        and isinstance(getattr(env, "data", None), mujoco.MjData)
    )


class _MujocoSlot:
    """What a saved state of one slot touches: the unwrapped ``MujocoEnv``, its ``TimeLimit``, its wrappers."""

    def __init__(self, sim: Any, time_limit: Any, wrappers: list[Any]) -> None:
        import mujoco

        self.sim, self.time_limit, self.wrappers = sim, time_limit, wrappers
        self.n_physics = int(mujoco.mj_stateSize(sim.model, _mj_spec()))
        self.n_body = int(sim.model.nbody)

    def size(self, obs_dim: int) -> int:
        """The length of this slot's state vector (see :data:`STATE_LAYOUT`)."""
        return 1 + self.n_physics + 6 * self.n_body + int(obs_dim)

    @staticmethod
    def of(slot: GymEnv) -> "_MujocoSlot | None":
        """The MuJoCo parts of a torchrl ``GymEnv`` slot, or None if it is no ``MujocoEnv`` under a ``TimeLimit``."""
        from gymnasium.wrappers import TimeLimit

        chain = _wrapper_chain(slot._env)
        limits = [w for w in chain if isinstance(w, TimeLimit)]
        sim = chain[-1]
        if not _is_mujoco_env(sim) or not limits:
            return None
        return _MujocoSlot(sim, limits[0], chain[:-1])
