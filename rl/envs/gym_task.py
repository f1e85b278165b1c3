"""A gymnasium-backed task's description (:class:`GymTask`) and the torchrl env of one of its slots."""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Categorical, Composite
from torchrl.envs import GymEnv
from torchrl.envs.gym_like import BaseInfoDictReader

from rl.envs import metaworld  # imports Meta-World itself only when a Meta-World task is built
from rl.envs.config import task_key
from rl.envs.gym_names import GYM, METAWORLD, PREFIX, families, family_of, is_gym_task, split_task_name, success_info_key
from rl.envs.gym_state import _is_mujoco_env
from rl.envs.sim import Variant

IS_SUCCESS = "is_success"  # the key success is read into, whichever key the env reports it under
IS_SUCCESS_REPORTED = "is_success_reported"
SUCCESS_RULES = ("auto", "info", "terminated", "none")


def _make_slot(gym_id: str, max_episode_steps: int | None, family: str = GYM) -> GymEnv:
    """One torchrl env of a task: ``GymEnv(gym_id)``, or a Meta-World env under a ``TimeLimit``."""
    if family == METAWORLD:
        from gymnasium.wrappers import TimeLimit
        from torchrl.envs import GymWrapper

        limit = metaworld.MAX_PATH_LENGTH if max_episode_steps is None else int(max_episode_steps)
        if not 1 <= limit <= metaworld.MAX_PATH_LENGTH:  # Meta-World refuses to step past its max_path_length
            raise ValueError(
                f"Meta-World episodes last at most {metaworld.MAX_PATH_LENGTH} steps; "
                f"task.max_episode_steps must be 1-{metaworld.MAX_PATH_LENGTH}, got {limit}"
            )
        env = GymWrapper(TimeLimit(metaworld.make_env(gym_id), max_episode_steps=limit))
        env.set_info_dict_reader(_SuccessReader(success_info_key(METAWORLD)))
        return env
    import gymnasium

    kwargs = {} if max_episode_steps is None else {"max_episode_steps": int(max_episode_steps)}
    try:
        env = GymEnv(gym_id, **kwargs)
    except gymnasium.error.Error as e:
        raise ValueError(
            f"unknown gymnasium environment id {gym_id!r}: {e} Use a registered id (task=gym task.id=Pendulum-v1; "
            "gymnasium.pprint_registry() lists them), or 'module:Id' for envs registered by another package"
        ) from e
    except ModuleNotFoundError as e:
        raise ValueError(f"gymnasium environment {gym_id!r} needs a module that is not installed: {e}") from e
    env.set_info_dict_reader(_SuccessReader(success_info_key(GYM)))
    return env


class GymTask:
    """What the collector and the runner read off a task class, for one gymnasium id.

    The :class:`~rl.envs.sim.TaskSim` class interface (``name``, ``max_steps``, ``state_layout``,
    ``state_dim()``, ``variants(split)``, ``variant_by_id(id)``), with a single variant 0.
    """

    def __init__(
        self,
        gym_id: str,
        max_episode_steps: int | None = None,
        success: str = "auto",
        family: str = GYM,
        terminate_on_success: bool | None = None,
        shaped_reward: bool | None = None,
    ) -> None:
        from gymnasium import spaces

        if success not in SUCCESS_RULES:
            raise ValueError(f"task.success must be one of {SUCCESS_RULES}, got {success!r}")
        if family not in families():
            raise ValueError(f"unknown task family {family!r}; the families are {families()}")
        if family == METAWORLD:
            metaworld.check_task_id(gym_id)  # a clear error before building anything
            success = "info"  # Meta-World's info["success"]
        probe = _make_slot(gym_id, max_episode_steps, family)
        try:
            inner = probe._env
            has_sim_state = _is_mujoco_env(inner.unwrapped)
            obs_space, act_space = inner.observation_space, inner.action_space
            fps = inner.unwrapped.metadata.get("render_fps")
            limit = max_episode_steps if max_episode_steps is not None else getattr(inner.spec, "max_episode_steps", None)
            if family == METAWORLD and limit is None:
                limit = inner._max_episode_steps  # the TimeLimit _make_slot put on it
            reports_success = False
            if success in ("auto", "info"):  # one step tells whether the env reports info["is_success"] (Meta-World: "success")
                inner.reset(seed=0)
                reports_success = success_info_key(family) in inner.step(act_space.sample())[-1]
        finally:
            probe.close()
        if success == "info" and not reports_success:
            raise ValueError(
                f"task.success=info but gym env {gym_id!r} reports no info['is_success']; "
                "use success=terminated (goal-reaching envs) or none"
            )
        if not isinstance(obs_space, spaces.Box):
            raise ValueError(
                f"gym env {gym_id!r} has observation space {obs_space}; GymTaskEnv needs a Box (flattened into the state)"
            )
        if not isinstance(act_space, spaces.Box):
            raise ValueError(f"gym env {gym_id!r} has action space {act_space}; GymTaskEnv (and SB3ChunkPolicy) need a Box")
        if not (np.all(np.isfinite(act_space.low)) and np.all(np.isfinite(act_space.high))):
            raise ValueError(f"gym env {gym_id!r} has an unbounded action Box ({act_space}); chunk policies need bounds")
        self.gym_id = gym_id
        self.family = family
        #: steps per second (the env's render_fps, which gymnasium's MuJoCo envs and Meta-World set to
        #: their control rate); None when the env declares none
        self.control_hz: float | None = float(fps) if fps else None
        self.name = family + ":" + gym_id
        #: an episode ends at its first success (Meta-World's default; gym envs end as they say)
        self.terminate_on_success = (family == METAWORLD) if terminate_on_success is None else bool(terminate_on_success)
        #: the env's own reward; else 1 at the step that succeeds and 0 elsewhere (Meta-World's default:
        #: its dense 0-10 reward summed over an episode that ends at success pays failing longer)
        self.shaped_reward = (family != METAWORLD) if shaped_reward is None else bool(shaped_reward)
        if family == GYM and not self.shaped_reward:
            raise ValueError("gym tasks keep their env's reward (task.shaped_reward applies to Meta-World only)")
        #: the episode length bound; None when the env has no TimeLimit (GymTaskEnv then refuses it)
        self.max_steps: int | None = None if limit is None else int(limit)
        self.observation_space, self.action_space = obs_space, act_space
        self.obs_shape = tuple(obs_space.shape)
        self.action_shape = tuple(act_space.shape)
        self.action_dim = int(np.prod(act_space.shape))
        self.state_layout: tuple[tuple[str, int], ...] = (("observation", int(np.prod(obs_space.shape))),)
        #: how a step's success is read: "info" (info["is_success"]), "terminated", or "none"
        self.success_rule = "info" if reports_success else ("none" if success == "auto" else success)
        #: whether episodes of this task can succeed at all (evaluation reports success only then)
        self.has_success = self.success_rule != "none"
        #: whether its envs save and restore simulator state (a gymnasium MujocoEnv): branched evaluation
        self.has_sim_state = bool(has_sim_state)

    def state_dim(self) -> int:
        return self.state_layout[0][1]

    def variants(self, split: str) -> list[Variant]:
        """Gym envs have no variants: variant 0 is both the seen and the unseen set. Meta-World's
        are its goals (:mod:`rl.envs.metaworld`)."""
        if self.family == METAWORLD:
            return metaworld.variants(self.gym_id, split)
        if split not in ("seen", "unseen"):
            raise ValueError(f"variant set must be 'seen' or 'unseen', got {split!r}")
        return [Variant(0, split)]

    def variant_by_id(self, vid: int) -> Variant:
        if self.family == METAWORLD:
            return metaworld.variant_by_id(vid)
        if int(vid) != 0:
            raise ValueError(f"gym envs have one variant (id 0), got {vid}")
        return Variant(0, "seen")

    def __repr__(self) -> str:
        return f"GymTask({self.gym_id!r}, max_steps={self.max_steps}, state_dim={self.state_dim()}, action_dim={self.action_dim})"


@functools.lru_cache(maxsize=64)
def gym_task(
    gym_id: str,
    max_episode_steps: int | None = None,
    success: str = "auto",
    family: str = GYM,
    terminate_on_success: bool | None = None,
    shaped_reward: bool | None = None,
) -> GymTask:
    """The (cached) :class:`GymTask` of a gymnasium id (or Meta-World task); a ``ValueError`` for an unknown one."""
    return GymTask(gym_id, max_episode_steps, success, family, terminate_on_success, shaped_reward)


class _SuccessReader(BaseInfoDictReader):
    """Reads ``info[info_key]`` (``"is_success"``; Meta-World: ``"success"``) into ``"is_success"``
    and whether the env reported it."""

    def __init__(self, info_key: str) -> None:
        self.info_key = info_key
        self._spec = Composite(
            {
                IS_SUCCESS: Categorical(2, shape=(1,), dtype=torch.bool),
                IS_SUCCESS_REPORTED: Categorical(2, shape=(1,), dtype=torch.bool),
            },
            shape=[],
        )

    def __call__(self, info_dict: dict[str, Any], tensordict: TensorDictBase) -> TensorDictBase:
        reported = self.info_key in info_dict
        value = bool(np.asarray(info_dict[self.info_key]).any()) if reported else False
        tensordict.set(IS_SUCCESS, torch.tensor([value]))
        tensordict.set(IS_SUCCESS_REPORTED, torch.tensor([reported]))
        return tensordict

    @property
    def info_spec(self) -> Composite:
        return self._spec


def prepare_config(cfg: Any) -> Any:
    """A typed collect/evaluate config for a gym-family task: without rerank-eval's ``branched``
    mode when the env has no simulator state, and with ``replan_every = 1`` for an SB3 base (its
    chunks have length 1). Other policies' chunks are as long as the policy makes them; a
    ``replan_every`` longer than that is the runner's error."""
    key = task_key(cfg.task)  # a missing id: clear error now
    if not is_gym_task(key):
        return cfg
    policy = cfg.policy
    base = policy.base if policy.name == "reranked" else policy  # a reranked policy's base is a mapping
    base_name = base["name"] if isinstance(base, Mapping) else base.name
    if base_name == "sb3":  # an SB3 agent acts one step at a time: its chunks have length 1
        cfg = dataclasses.replace(cfg, replan_every=1)
    modes = getattr(cfg, "modes", None)  # rerank-eval's: its default modes include branched, which restores simulator states
    if modes is not None and "branched" in modes and not task_supports_state(key):
        print(
            f"gym task {split_task_name(key)}: skipping rerank-eval's branched mode (it restores simulator states, "
            "which only MuJoCo-backed gym envs expose)"
        )
        cfg = dataclasses.replace(cfg, modes=[m for m in modes if m != "branched"])
    return cfg


def task_supports_state(task: str) -> bool:
    """Whether envs of a gym-family task save and restore their simulator state."""
    return gym_task(split_task_name(task), family=family_of(task) or GYM).has_sim_state


def gym_supports_state(gym_id: str) -> bool:
    """Whether envs of ``gym_id`` save and restore their simulator state (gymnasium ``MujocoEnv``s do)."""
    return task_supports_state(PREFIX + str(gym_id))
