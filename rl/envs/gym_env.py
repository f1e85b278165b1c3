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
* **No simulator state.** :meth:`GymTaskEnv.get_state` / :meth:`~GymTaskEnv.set_state` raise
  ``NotImplementedError``: branched evaluation needs a MuJoCo task (``rerank-eval modes=[online,offline]``).
* **Replanning.** Every policy acting on a gym env emits one-step chunks, so ``replan_every`` is
  1: :func:`prepare_config` sets it (and ``chunk_len``) to 1 in ``rerank-collect`` /
  ``rerank-eval`` configs, whatever the command line says (and drops rerank-eval's ``branched``
  mode); :class:`~rl.data.rollout.RolloutRunner` used directly raises for ``replan_every > chunk_len``.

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
    """A collect/evaluate config with ``replan_every = chunk_len = 1`` when its task is a gym env."""
    if not is_gym_task(str(cfg["task"]["name"])):
        return cfg
    task_key(cfg["task"])  # a missing id: clear error now
    out = {**cfg, "replan_every": 1, "chunk_len": 1}
    modes = cfg.get("modes")
    if modes is not None and "branched" in modes:  # rerank-eval: its default modes include branched
        print("gym task: skipping rerank-eval's branched mode (it restores simulator states, which gym envs do not expose)")
        out["modes"] = [m for m in modes if m != "branched"]
    return out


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
    #: RolloutRunner: no simulator state to record in decision rows (see get_state)
    supports_sim_state = False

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

    # ------------------------------------------------------------------ helpers
    @property
    def num_envs(self) -> int:
        return self.batch_size[0]

    def observation(self) -> TensorDict:
        """The current observation of every slot (no stepping)."""
        return TensorDict({keys.OBS: TensorDict({"state": self._obs.clone()}, batch_size=self.batch_size)},
                          batch_size=self.batch_size)

    def get_state(self, i: int) -> np.ndarray:
        raise NotImplementedError(
            f"gym env {self.gym_id!r} has no saved/restored simulator state: branched evaluation (and any "
            "restore of a decision's sim_state) needs a MuJoCo task; evaluate gym envs with modes=[online,offline]"
        )

    def set_state(self, i: int, state: np.ndarray) -> None:
        self.get_state(i)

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
