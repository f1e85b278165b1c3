"""Any gymnasium environment as a batched task env: ``GymTaskEnv`` over torchrl ``GymEnv`` slots.

``rerank-collect task=gym task.id=Pendulum-v1 policy=sb3 policy.path=ppo.zip out=data/pendulum_ppo``
records standard benchmarks exactly like the robot tasks: whole episodes, step and decision rows,
the same dataset layout, critics and rerankers. What differs from :class:`~rl.envs.env.TaskEnv`:

* **Slots.** ``num_envs`` torchrl :class:`~torchrl.envs.GymEnv` instances of one id, stepped one
  after the other inside one ``step`` call (batch ``[B]``). Slot ``i`` is reset with
  ``reset_seed[i]`` (``env.reset(seed=...)``), so episode ``e`` of a collection is reproducible.
  A slot whose episode ended and that was not reset again holds: its action is ignored and it
  reports its last observation and flags with reward 0 (gymnasium does not define stepping past
  the end of an episode).
* **Keys.** ``("observation", "state")`` float32 ``[B, S]`` (the Box observation flattened),
  ``"reward"`` ``[B, 1]``, ``"done" | "terminated" | "truncated" | "success"`` bool ``[B, 1]``.
  No pose, no joints, no DIK: policies act with ``"action"`` ``[B, A]`` in the env's own units
  (clipped to the action Box, as SB3's ``predict`` clips). Chunk length is 1: the
  :class:`~rl.data.rollout.RolloutRunner` passes ``chunk[:, 0]``, and decision rows hold
  ``chunk [1, A]`` with ``k = 1``.
* **Success** (task config ``task.success``): ``auto`` (default) reads ``info["is_success"]``
  when the env reports it (goal-conditioned envs, e.g. gymnasium-robotics) and otherwise says the
  task *has no success signal* (``has_success`` false: evaluation then judges arms by their
  returns alone); ``info`` requires ``is_success``; ``terminated`` counts reaching a terminal
  state before the time limit (right for goal-reaching envs such as MountainCarContinuous, wrong
  for envs that terminate by failing, such as Hopper, which is why it is never the default);
  ``none``: no success signal. An episode succeeds when any of its steps does.
* **Variants.** Gym envs have none: one variant, id 0, serves both ``"seen"`` and ``"unseen"``
  (so split critics by episode, which ``rerank-train-critic split_by=auto`` does with 1 variant).
* **Episode length** comes from the env's ``TimeLimit`` (``spec.max_episode_steps``) or the
  ``max_episode_steps`` argument (task config ``task.max_episode_steps``); an env with neither is
  an error, since a recorded episode must end.
* **Simulator state** (MuJoCo envs only). For envs built on gymnasium's ``MujocoEnv`` (Reacher,
  Hopper, Pusher, Ant, ...) :meth:`GymTaskEnv.get_state` returns a float64 vector that continues an
  episode bit for bit after :meth:`~GymTaskEnv.set_state` (the ``TimeLimit`` step count, MuJoCo's
  ``mjSTATE_INTEGRATION`` state, the body positions the env reads before its next step, and the
  cached observation; :data:`STATE_LAYOUT`), so decision rows record ``sim_state``, start digests
  hash the physics, and ``rerank-eval``'s branched mode runs. Other envs (Pendulum, ...) raise
  ``NotImplementedError`` (evaluate them with ``modes=[online,offline]``); ``supports_sim_state``
  says which.
* **Replanning.** Every policy acting on a gym env emits one-step chunks, so ``replan_every`` is
  1: :func:`prepare_config` sets it (and ``chunk_len``) to 1 in ``rerank-collect`` /
  ``rerank-eval`` configs, whatever the command line says (and drops rerank-eval's ``branched``
  mode for envs without simulator state); :class:`~rl.data.rollout.RolloutRunner` used directly
  raises for ``replan_every > chunk_len``.

Task names: the task config ``{name: gym, id: <gymnasium id>}`` (``configs/task/gym.yaml``) is
the task ``"gym:<id>"`` everywhere else (manifests, ``rl.envs.registry.task_class``,
``rl.envs.env.make_env``); :func:`task_key` maps one to the other.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase, GymEnv
from torchrl.envs.gym_like import BaseInfoDictReader

from rl import keys
from rl.envs.sim import Variant
from rl.envs.specs import done_spec, parse_reset_request, start_request_spec

GYM = "gym"
PREFIX = GYM + ":"
IS_SUCCESS = "is_success"
IS_SUCCESS_REPORTED = "is_success_reported"
SUCCESS_RULES = ("auto", "info", "terminated", "none")


# ----------------------------------------------------------------------------- task names
def is_gym_task(name: str) -> bool:
    return name == GYM or name.startswith(PREFIX)


def split_task_name(name: str, gym_id: str | None = None) -> str:
    """The gymnasium id of ``"gym:<id>"`` (or of ``"gym"`` with ``gym_id``)."""
    if name.startswith(PREFIX):
        inner = name[len(PREFIX):]
        if gym_id is not None and gym_id != inner:
            raise ValueError(f"task {name!r} names gym id {inner!r} but gym_id={gym_id!r} was also given")
        gym_id = inner
    elif name != GYM:
        raise ValueError(f"{name!r} is not a gym task name ('gym:<gymnasium id>')")
    if not gym_id or gym_id == "???":
        raise ValueError("task 'gym' needs a gymnasium environment id: task=gym task.id=Pendulum-v1 "
                         "(in Python: make_env('gym:Pendulum-v1') or make_env('gym', gym_id='Pendulum-v1'))")
    return str(gym_id)


def task_key(task_cfg: Mapping[str, Any]) -> str:
    """The task name a task config stands for: ``"gym:<id>"`` for ``{name: gym, id: <id>}``, else ``name``."""
    name = str(task_cfg["name"])
    if not is_gym_task(name):
        return name
    return PREFIX + split_task_name(name, task_cfg.get("id"))


def env_options(task_cfg: Mapping[str, Any]) -> dict[str, Any]:
    """Extra ``make_env`` keyword arguments of a task config (gym tasks: ``max_episode_steps``, ``success``)."""
    if not is_gym_task(str(task_cfg["name"])):
        return {}
    out: dict[str, Any] = {}
    if task_cfg.get("max_episode_steps") is not None:
        out["max_episode_steps"] = int(task_cfg["max_episode_steps"])
    if task_cfg.get("success") not in (None, "auto"):
        out["success"] = str(task_cfg["success"])
    return out


def prepare_config(cfg: dict) -> dict:
    """A collect/evaluate config with ``replan_every = chunk_len = 1`` when its task is a gym env
    (and without rerank-eval's ``branched`` mode when that env has no simulator state)."""
    if not is_gym_task(str(cfg["task"]["name"])):
        return cfg
    gym_id = split_task_name(task_key(cfg["task"]))  # a missing id: clear error now
    out = {**cfg, "replan_every": 1, "chunk_len": 1}
    modes = cfg.get("modes")
    # rerank-eval: its default modes include branched, which restores simulator states
    if modes is not None and "branched" in modes and not gym_supports_state(gym_id):
        print(f"gym task {gym_id}: skipping rerank-eval's branched mode (it restores simulator states, "
              "which only MuJoCo-backed gym envs expose)")
        out["modes"] = [m for m in modes if m != "branched"]
    return out


def gym_supports_state(gym_id: str) -> bool:
    """Whether envs of ``gym_id`` save and restore their simulator state (gymnasium ``MujocoEnv``s do)."""
    return gym_task(str(gym_id)).has_sim_state


# ----------------------------------------------------------------------------- simulator state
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
    return (isinstance(env, MujocoEnv) and isinstance(getattr(env, "model", None), mujoco.MjModel)
            and isinstance(getattr(env, "data", None), mujoco.MjData))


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


# ----------------------------------------------------------------------------- the task description
def _make_slot(gym_id: str, max_episode_steps: int | None) -> GymEnv:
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
    env.set_info_dict_reader(_SuccessReader())
    return env


class GymTask:
    """What the collector and the runner read off a task class, for one gymnasium id.

    The :class:`~rl.envs.sim.TaskSim` class interface (``name``, ``max_steps``, ``state_layout``,
    ``state_dim()``, ``variants(split)``, ``variant_by_id(id)``), with a single variant 0.
    """

    def __init__(self, gym_id: str, max_episode_steps: int | None = None, success: str = "auto") -> None:
        from gymnasium import spaces

        if success not in SUCCESS_RULES:
            raise ValueError(f"task.success must be one of {SUCCESS_RULES}, got {success!r}")
        probe = _make_slot(gym_id, max_episode_steps)
        try:
            inner = probe._env
            has_sim_state = _is_mujoco_env(inner.unwrapped)
            obs_space, act_space = inner.observation_space, inner.action_space
            limit = max_episode_steps if max_episode_steps is not None else getattr(inner.spec, "max_episode_steps", None)
            reports_success = False
            if success in ("auto", "info"):  # one step tells whether the env reports info["is_success"]
                inner.reset(seed=0)
                reports_success = IS_SUCCESS in inner.step(act_space.sample())[-1]
        finally:
            probe.close()
        if success == "info" and not reports_success:
            raise ValueError(f"task.success=info but gym env {gym_id!r} reports no info['is_success']; "
                             "use success=terminated (goal-reaching envs) or none")
        if not isinstance(obs_space, spaces.Box):
            raise ValueError(f"gym env {gym_id!r} has observation space {obs_space}; GymTaskEnv needs a Box (flattened into the state)")
        if not isinstance(act_space, spaces.Box):
            raise ValueError(f"gym env {gym_id!r} has action space {act_space}; GymTaskEnv (and SB3ChunkPolicy) need a Box")
        if not (np.all(np.isfinite(act_space.low)) and np.all(np.isfinite(act_space.high))):
            raise ValueError(f"gym env {gym_id!r} has an unbounded action Box ({act_space}); chunk policies need bounds")
        self.gym_id = gym_id
        self.name = PREFIX + gym_id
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

    @staticmethod
    def variants(split: str) -> list[Variant]:
        """Gym envs have no variants: variant 0 is both the seen and the unseen set."""
        if split not in ("seen", "unseen"):
            raise ValueError(f"variant set must be 'seen' or 'unseen', got {split!r}")
        return [Variant(0, split)]

    @staticmethod
    def variant_by_id(vid: int) -> Variant:
        if int(vid) != 0:
            raise ValueError(f"gym envs have one variant (id 0), got {vid}")
        return Variant(0, "seen")

    def __repr__(self) -> str:
        return f"GymTask({self.gym_id!r}, max_steps={self.max_steps}, state_dim={self.state_dim()}, action_dim={self.action_dim})"


@functools.lru_cache(maxsize=64)
def gym_task(gym_id: str, max_episode_steps: int | None = None, success: str = "auto") -> GymTask:
    """The (cached) :class:`GymTask` of a gymnasium id; a ``ValueError`` for an unknown id."""
    return GymTask(gym_id, max_episode_steps, success)


class _SuccessReader(BaseInfoDictReader):
    """Reads ``info["is_success"]`` into ``"is_success"`` and whether the env reported it."""

    def __init__(self) -> None:
        self._spec = Composite(
            {IS_SUCCESS: Categorical(2, shape=(1,), dtype=torch.bool),
             IS_SUCCESS_REPORTED: Categorical(2, shape=(1,), dtype=torch.bool)},
            shape=[],
        )

    def __call__(self, info_dict: dict[str, Any], tensordict: TensorDictBase) -> TensorDictBase:
        reported = IS_SUCCESS in info_dict
        value = bool(np.asarray(info_dict[IS_SUCCESS]).any()) if reported else False
        tensordict.set(IS_SUCCESS, torch.tensor([value]))
        tensordict.set(IS_SUCCESS_REPORTED, torch.tensor([reported]))
        return tensordict

    @property
    def info_spec(self) -> Composite:
        return self._spec


# ----------------------------------------------------------------------------- the batched env
class GymTaskEnv(EnvBase):
    """``num_envs`` torchrl ``GymEnv`` slots of one gymnasium id, stepped with ``"action"`` ``[B, A]``."""

    batch_locked = True

    def __init__(self, gym_id: str, num_envs: int = 1, variant_set: str = "seen", seed: int = 0,
                 max_episode_steps: int | None = None, device: str = "cpu", success: str = "auto"):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        task = gym_task(str(gym_id), None if max_episode_steps is None else int(max_episode_steps), str(success))
        if task.max_steps is None or task.max_steps < 1:
            raise ValueError(
                f"gym env {gym_id!r} has no TimeLimit (spec.max_episode_steps is None): pass task.max_episode_steps=N "
                "(make_env(..., max_episode_steps=N)) so that every episode ends"
            )
        self.task = task
        self.task_cls = task  # the runner reads max_steps here, as from a TaskSim class
        self.gym_id = task.gym_id
        self.task_name = task.name
        self.variant_set = variant_set
        self.variants = task.variants(variant_set)
        self.max_steps = task.max_steps
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.slots: list[GymEnv] = [_make_slot(task.gym_id, max_episode_steps) for _ in range(num_envs)]
        b, s, a = num_envs, task.state_dim(), task.action_dim
        self.observation_spec = Composite(
            observation=Composite(state=Unbounded(shape=(b, s)), shape=(b,)),
            success=Categorical(2, shape=(b, 1), dtype=torch.bool),
            shape=(b,),
        )
        low = torch.as_tensor(task.action_space.low, dtype=torch.float32).reshape(-1)
        high = torch.as_tensor(task.action_space.high, dtype=torch.float32).reshape(-1)
        self._low, self._high = low, high
        self.action_spec = Bounded(low.expand(b, a), high.expand(b, a), shape=(b, a))
        self.reward_spec = Unbounded(shape=(b, 1))
        self.full_done_spec = done_spec(b)
        self.state_spec = start_request_spec(b)
        self._start_seed = torch.zeros(b, dtype=torch.int64)
        self._obs = torch.zeros(b, s)
        self._flags = torch.zeros(b, 4, dtype=torch.bool)  # terminated, truncated, done, success of the last step
        self._ended = np.ones(b, dtype=bool)  # no episode running in the slot (never reset, or ended)
        self._rng = np.random.default_rng(seed)
        self._mujoco = [_MujocoSlot.of(slot) for slot in self.slots]  # None: a slot without simulator state

    # ------------------------------------------------------------------ helpers
    @property
    def num_envs(self) -> int:
        return self.batch_size[0]

    def observation(self) -> TensorDict:
        """The current observation of every slot (no stepping)."""
        return TensorDict({keys.OBS: TensorDict({"state": self._obs.clone()}, batch_size=self.batch_size)},
                          batch_size=self.batch_size)

    @property
    def supports_sim_state(self) -> bool:
        """Whether every slot saves and restores its simulator state (MuJoCo envs): RolloutRunner then
        records ``sim_state`` in decision rows and start digests hash it."""
        return all(m is not None for m in self._mujoco)

    def sim_state_size(self, i: int = 0) -> int:
        """The length of slot ``i``'s state vector (:data:`STATE_LAYOUT`)."""
        return self._mujoco_slot(i).size(self.task.state_dim())

    def _mujoco_slot(self, i: int) -> _MujocoSlot:
        if not 0 <= int(i) < self.num_envs:
            raise IndexError(f"slot {i} out of range: this env has {self.num_envs} slots")
        mj = self._mujoco[int(i)]
        if mj is None:
            raise NotImplementedError(
                f"gym env {self.gym_id!r} is not MuJoCo-backed (no gymnasium MujocoEnv) and has no saved/restored "
                "simulator state: branched evaluation (and any restore of a decision's sim_state) needs a MuJoCo "
                "task; evaluate this env with modes=[online,offline]"
            )
        return mj

    def get_state(self, i: int) -> np.ndarray:
        """Slot ``i``'s simulator state: a float64 vector (:data:`STATE_LAYOUT`) from which
        :meth:`set_state` continues the episode bit for bit (same observations, rewards, time limit)."""
        import mujoco

        mj = self._mujoco_slot(i)
        elapsed = mj.time_limit._elapsed_steps
        if elapsed is None:
            raise RuntimeError(f"slot {i} of gym env {self.gym_id!r} was never reset: reset it before get_state")
        model, data = mj.sim.model, mj.sim.data
        physics = np.empty(mj.n_physics, dtype=np.float64)
        mujoco.mj_getState(model, data, physics, _mj_spec())
        return np.concatenate([np.array([float(elapsed)]), physics, data.xpos.ravel(), data.xipos.ravel(),
                               self._obs[i].numpy().astype(np.float64)])

    def set_state(self, i: int, state: np.ndarray) -> None:
        """Restore slot ``i`` to a vector from :meth:`get_state` (of this gym id): physics, the time
        limit's step count, the cached observation; the slot's episode is running again."""
        import mujoco

        mj = self._mujoco_slot(i)
        state = np.asarray(state, dtype=np.float64)
        want = mj.size(self.task.state_dim())
        if state.ndim != 1 or state.size != want:
            raise ValueError(f"a {self.gym_id} simulator state is a vector of {want} values, got shape {tuple(state.shape)}: "
                             f"pass one that get_state of a {self.gym_id} env returned")
        if not np.isfinite(state).all():
            raise ValueError(f"the {self.gym_id} simulator state contains NaN or inf; pass one that get_state returned")
        elapsed = state[0]
        if elapsed < 0 or elapsed != np.floor(elapsed):
            raise ValueError(f"the {self.gym_id} simulator state's first value (the elapsed step count) must be a "
                             f"whole number >= 0, got {elapsed}")
        n_body3 = 3 * mj.n_body
        physics, rest = np.split(state[1:], [mj.n_physics])
        xpos, xipos, obs = np.split(rest, [n_body3, 2 * n_body3])
        model, data = mj.sim.model, mj.sim.data
        mujoco.mj_setState(model, data, physics, _mj_spec())
        mujoco.mj_forward(model, data)  # derived quantities at the restored state (contacts, sensors, ...)
        mujoco.mj_rnePostConstraint(model, data)  # as after a step (cfrc_ext, which Ant observes)
        # A step leaves the kinematics of its last substep's start, which some envs read before
        # stepping again: put back the saved ones so the next reward is the one it would have been.
        data.xpos[:] = xpos.reshape(mj.n_body, 3)
        data.xipos[:] = xipos.reshape(mj.n_body, 3)
        mj.time_limit._elapsed_steps = int(elapsed)
        for wrapper in mj.wrappers:  # a restored state counts as a reset (OrderEnforcing)
            if hasattr(wrapper, "_has_reset"):
                wrapper._has_reset = True
        self._obs[i] = torch.from_numpy(obs.astype(np.float32))
        self._flags[i] = False
        self._ended[i] = False

    def _state_of(self, td: TensorDictBase) -> torch.Tensor:
        return td.get("observation").reshape(-1).to(torch.float32)

    # ------------------------------------------------------------------ EnvBase
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        b = self.num_envs
        mask, seeds, variants = parse_reset_request(tensordict, b)
        for i in torch.nonzero(mask).flatten().tolist():
            if variants is not None:
                self.task.variant_by_id(int(variants[i]))  # only variant 0 exists
            seed = int(seeds[i]) if seeds is not None else int(self._rng.integers(2**31))
            td = self.slots[i].reset(seed=seed)
            self._start_seed[i] = seed
            self._obs[i] = self._state_of(td)
            self._flags[i] = False
            self._ended[i] = False
        out = self.observation()
        false = torch.zeros(b, 1, dtype=torch.bool)
        out.update({"done": false.clone(), "terminated": false.clone(), "truncated": false.clone(), "success": false.clone(),
                    keys.RESET_SEED: self._start_seed.clone(), keys.RESET_VARIANT: torch.zeros(b, dtype=torch.int64)})
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        b, a = self.num_envs, self.task.action_dim
        action = tensordict.get("action")
        if action.shape != (b, a):
            raise ValueError(f"action must be [{b}, {a}] for gym env {self.gym_id!r}, got {tuple(action.shape)}")
        action = action.detach().to(torch.float32).cpu()
        if not torch.isfinite(action).all():
            raise ValueError("action contains NaN or inf; refusing to send it to the gym env")
        action = torch.maximum(torch.minimum(action, self._high), self._low)
        reward = torch.zeros(b, 1)
        for i, slot in enumerate(self.slots):
            if self._ended[i]:
                continue  # hold: the slot's episode is over (see the module doc)
            nxt = slot.step(TensorDict({"action": action[i].reshape(self.task.action_shape)}, batch_size=[])).get("next")
            term, trunc = bool(nxt.get("terminated").any()), bool(nxt.get("truncated").any())
            rule = self.task.success_rule
            if rule == "info":
                succ = bool(nxt.get(IS_SUCCESS_REPORTED).any()) and bool(nxt.get(IS_SUCCESS).any())
            else:
                succ = rule == "terminated" and term and not trunc
            reward[i, 0] = float(nxt.get("reward").reshape(-1)[0])
            self._obs[i] = self._state_of(nxt)
            self._flags[i] = torch.tensor([term, trunc, term or trunc, succ])
            self._ended[i] = term or trunc
        out = self.observation()
        f = self._flags.clone()
        out.update({"reward": reward, "terminated": f[:, 0:1], "truncated": f[:, 1:2], "done": f[:, 2:3], "success": f[:, 3:4]})
        return out

    def _set_seed(self, seed: int | None) -> None:
        self._rng = np.random.default_rng(seed)

    def close(self, *, raise_if_closed: bool = True) -> None:
        for slot in getattr(self, "slots", []):
            slot.close()
        super().close(raise_if_closed=raise_if_closed)


def make_gym_env(task: str = GYM, num_envs: int = 1, variant_set: str = "seen", seed: int = 0, *,
                 gym_id: str | None = None, max_episode_steps: int | None = None, success: str = "auto") -> GymTaskEnv:
    """``GymTaskEnv`` for ``"gym:<id>"`` (or ``"gym"`` with ``gym_id``); no transform: act with ``"action"``."""
    return GymTaskEnv(split_task_name(task, gym_id), num_envs, variant_set, seed, max_episode_steps, success=success)
