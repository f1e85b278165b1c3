"""Gymnasium-backed task families as batched task envs: ``GymTaskEnv`` over torchrl ``GymEnv`` slots.

Two families: any registered gymnasium id (``task=gym task.id=Pendulum-v1``, the task
``"gym:Pendulum-v1"``) and Meta-World's Sawyer tasks (``task=metaworld task.id=assembly-v3``, the
task ``"metaworld:assembly-v3"``; what is Meta-World's own is in :mod:`rl.envs.metaworld`).
``rerank-collect task=gym task.id=Pendulum-v1 policy=sb3 policy.path=ppo.zip out=data/pendulum_ppo``
records standard benchmarks exactly like the robot tasks: whole episodes, step and decision rows,
the same dataset layout, critics and rerankers. What differs from :class:`~rl.envs.env.TaskEnv`:

* **Slots.** ``num_envs`` torchrl :class:`~torchrl.envs.GymEnv` instances of one id, stepped one
  after the other inside one ``step`` call (batch ``[B]``). Slot ``i`` is reset with
  ``reset_seed[i]`` (``env.reset(seed=...)``) and ``reset_variant[i]``, so episode ``e`` of a
  collection is reproducible. A slot whose episode ended and that was not reset again holds: its
  action is ignored and it reports its last observation and flags with reward 0 (gymnasium does not
  define stepping past the end of an episode).
* **Keys.** ``("observation", "state")`` float32 ``[B, S]`` (the Box observation flattened),
  ``"reward"`` ``[B, 1]``, ``"done" | "terminated" | "truncated" | "success"`` bool ``[B, 1]``.
  No pose, no joints, no DIK: policies act with ``"action"`` ``[B, A]`` in the env's own units
  (clipped to the action Box, as SB3's ``predict`` clips).
* **Chunks** are as long as the policy makes them (``chunk [T, A]``): an SB3 agent's have length
  1, so :func:`prepare_config` makes an SB3 base replan every step; a flow trained on chunked data,
  or a feedback controller run ahead (:mod:`rl.policies.lookahead`), propose longer ones, executed
  ``replan_every`` steps at a time.
* **Success** (task config ``task.success``): ``auto`` (default) reads ``info["is_success"]``
  when the env reports it (goal-conditioned envs, e.g. gymnasium-robotics) and otherwise says the
  task *has no success signal* (``has_success`` false: evaluation then judges arms by their
  returns alone); ``info`` requires ``is_success``; ``terminated`` counts reaching a terminal
  state before the time limit (right for goal-reaching envs such as MountainCarContinuous, wrong
  for envs that terminate by failing, such as Hopper, which is why it is never the default);
  ``none``: no success signal. An episode succeeds when any of its steps does. Meta-World:
  ``info["success"]``, and the episode ends at its first success (``terminate_on_success``).
* **Variants.** Gym envs have none: one variant, id 0, serves both ``"seen"`` and ``"unseen"``
  (so split critics by episode, which ``rerank-train-critic split_by=auto`` does with 1 variant).
  Meta-World's are its goals.
* **Episode length** comes from the env's ``TimeLimit`` (``spec.max_episode_steps``) or the
  ``max_episode_steps`` argument (task config ``task.max_episode_steps``); an env with neither is
  an error, since a recorded episode must end.
* **Simulator state** (MuJoCo envs only). For envs built on gymnasium's ``MujocoEnv`` (Reacher,
  Hopper, Pusher, Ant, Meta-World, ...) :meth:`GymTaskEnv.get_state` returns a float64 vector that
  continues an episode bit for bit after :meth:`~GymTaskEnv.set_state` (the ``TimeLimit`` step
  count, MuJoCo's ``mjSTATE_INTEGRATION`` state, the body positions the env reads before its next
  step, and the cached observation; :data:`STATE_LAYOUT`; Meta-World's bookkeeping after them), so
  decision rows record ``sim_state``, start digests hash the physics, and ``rerank-eval``'s
  branched mode, ``videos=K`` and ``rerank-render`` (:class:`GymReplaySim`) run. Other envs
  (Pendulum, ...) raise ``NotImplementedError`` (evaluate them with ``modes=[online,offline]``);
  ``supports_sim_state`` says which.

Task names: the task config ``{name: gym, id: <gymnasium id>}`` (``configs/task/gym.yaml``) is
the task ``"gym:<id>"`` everywhere else (manifests, ``rl.envs.registry.task_class``,
``rl.envs.env.make_env``); :func:`task_key` maps one to the other (``{name: metaworld, id: ...}``
likewise).
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase, GymEnv

from rl import keys
from rl.envs import metaworld  # imports Meta-World itself only when a Meta-World task is built
from rl.envs.config import env_options, task_key  # noqa: F401
from rl.envs.gym_names import GYM, METAWORLD, PREFIX, family_of, is_gym_task, split_task_name  # noqa: F401
from rl.envs.gym_save import check_state, read_state, split_state, write_state
from rl.envs.gym_state import MJ_STATE_SPEC_NAME, STATE_LAYOUT, _mj_spec, _MujocoSlot  # noqa: F401
from rl.envs.gym_task import (
    IS_SUCCESS,
    IS_SUCCESS_REPORTED,
    SUCCESS_RULES,  # noqa: F401 (re-exported: rl.envs.gym_env is the gym tasks' public module)
    GymTask,  # noqa: F401
    _make_slot,
    gym_supports_state,  # noqa: F401
    gym_task,
    prepare_config,  # noqa: F401
    task_supports_state,  # noqa: F401
)
from rl.envs.specs import done_spec, parse_reset_request, start_request_spec


class _NoBookkeeping:
    """A gymnasium env's slots keep nothing beside the env itself (Meta-World's:
    :class:`rl.envs.metaworld.GoalBookkeeping`)."""

    size = 0

    def before_reset(self, mj, vid: int) -> None:
        pass

    def after_reset(self, mj) -> None:
        pass

    def state(self, mj) -> np.ndarray:
        return np.zeros(0)

    def enter(self, mj, slot, extra: np.ndarray) -> None:
        return None

    def restore(self, mj, extra: np.ndarray) -> None:
        pass


# ----------------------------------------------------------------------------- the batched env
class GymTaskEnv(EnvBase):
    """``num_envs`` torchrl ``GymEnv`` slots of one gymnasium id, stepped with ``"action"`` ``[B, A]``."""

    batch_locked = True

    def __init__(
        self,
        gym_id: str,
        num_envs: int = 1,
        variant_set: str = "seen",
        seed: int = 0,
        max_episode_steps: int | None = None,
        device: str = "cpu",
        success: str = "auto",
        *,
        family: str = GYM,
        terminate_on_success: bool | None = None,
        shaped_reward: bool | None = None,
    ):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        task = gym_task(
            str(gym_id),
            None if max_episode_steps is None else int(max_episode_steps),
            str(success),
            family,
            terminate_on_success,
            shaped_reward,
        )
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
        self.slots: list[GymEnv] = [_make_slot(task.gym_id, max_episode_steps, task.family) for _ in range(num_envs)]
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
        self._variant = torch.full((b,), self.variants[0].id, dtype=torch.int64)
        self._obs = torch.zeros(b, s)
        self._flags = torch.zeros(b, 4, dtype=torch.bool)  # terminated, truncated, done, success of the last step
        self._ended = np.ones(b, dtype=bool)  # no episode running in the slot (never reset, or ended)
        self._rng = np.random.default_rng(seed)
        self._mujoco = [_MujocoSlot.of(slot) for slot in self.slots]  # None: a slot without simulator state
        #: what the family keeps beside the env in each slot (its resets, the end of its state vector)
        self._book = metaworld.GoalBookkeeping(task.gym_id) if task.family == METAWORLD else _NoBookkeeping()

    # ------------------------------------------------------------------ helpers
    @property
    def num_envs(self) -> int:
        return self.batch_size[0]

    def observation(self) -> TensorDict:
        """The current observation of every slot (no stepping)."""
        return TensorDict(
            {keys.OBS: TensorDict({"state": self._obs.clone()}, batch_size=self.batch_size)}, batch_size=self.batch_size
        )

    @property
    def supports_sim_state(self) -> bool:
        """Whether every slot saves and restores its simulator state (MuJoCo envs): RolloutRunner then
        records ``sim_state`` in decision rows and start digests hash it."""
        return all(m is not None for m in self._mujoco)

    def sim_state_size(self, i: int = 0) -> int:
        """The length of slot ``i``'s state vector (:data:`STATE_LAYOUT`)."""
        return self._mujoco_slot(i).size(self.task.state_dim()) + self._book.size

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
        mj = self._mujoco_slot(i)
        elapsed = mj.time_limit._elapsed_steps
        if elapsed is None:
            raise RuntimeError(f"slot {i} of gym env {self.gym_id!r} was never reset: reset it before get_state")
        return read_state(mj, elapsed, self._obs[i].numpy().astype(np.float64), self._book.state(mj))

    def set_state(self, i: int, state: np.ndarray) -> None:
        """Restore slot ``i`` to a vector from :meth:`get_state` (of this gym id): physics, the time
        limit's step count, the cached observation; the slot's episode is running again."""
        mj = self._mujoco_slot(i)
        state = np.asarray(state, dtype=np.float64)
        check_state(state, mj.size(self.task.state_dim()) + self._book.size, self.gym_id)
        elapsed, physics, xpos, xipos, obs, extra = split_state(mj, state, self._book.size)
        vid = self._book.enter(mj, self.slots[i], extra)
        if vid is not None:
            self._variant[i] = vid
        write_state(mj, int(elapsed), physics, xpos, xipos)
        self._book.restore(mj, extra)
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
                vid = self.task.variant_by_id(int(variants[i])).id  # gym envs: only variant 0 exists
            else:
                vid = self.variants[int(self._rng.integers(len(self.variants)))].id
            self._book.before_reset(self._mujoco[i], vid)
            self._variant[i] = vid
            seed = int(seeds[i]) if seeds is not None else int(self._rng.integers(2**31))
            td = self.slots[i].reset(seed=seed)
            self._book.after_reset(self._mujoco[i])
            self._start_seed[i] = seed
            self._obs[i] = self._state_of(td)
            self._flags[i] = False
            self._ended[i] = False
        out = self.observation()
        false = torch.zeros(b, 1, dtype=torch.bool)
        out.update(
            {
                "done": false.clone(),
                "terminated": false.clone(),
                "truncated": false.clone(),
                "success": false.clone(),
                keys.RESET_SEED: self._start_seed.clone(),
                keys.RESET_VARIANT: self._variant.clone(),
            }
        )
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
            if succ and self.task.terminate_on_success and not term:
                term, trunc = True, False  # the episode ends at its first success (Meta-World: see rl.envs.metaworld)
            reward[i, 0] = float(nxt.get("reward").reshape(-1)[0]) if self.task.shaped_reward else float(succ)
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


def make_gym_env(
    task: str = GYM,
    num_envs: int = 1,
    variant_set: str = "seen",
    seed: int = 0,
    *,
    gym_id: str | None = None,
    max_episode_steps: int | None = None,
    success: str = "auto",
    terminate_on_success: bool | None = None,
    shaped_reward: bool | None = None,
) -> GymTaskEnv:
    """``GymTaskEnv`` for ``"gym:<id>"`` or ``"metaworld:<id>"`` (or the family name with ``gym_id``);
    no transform: act with ``"action"``."""
    return GymTaskEnv(
        split_task_name(task, gym_id),
        num_envs,
        variant_set,
        seed,
        max_episode_steps,
        success=success,
        family=family_of(task) or GYM,
        terminate_on_success=terminate_on_success,
        shaped_reward=shaped_reward,
    )


class GymReplaySim:
    """One slot of a :class:`GymTaskEnv` behind the simulator interface an episode replay and a
    renderer use (:class:`rl.envs.render.EpisodeReplay`): ``reset(variant, seed)``, ``step(action)``,
    ``get_state`` / ``set_state``, ``state()``, and the MuJoCo ``model`` and ``data``. Only envs
    with simulator state (MuJoCo-backed) have a scene to render."""

    def __init__(self, task: str) -> None:
        self.env = make_gym_env(task)
        if not self.env.supports_sim_state:
            raise ValueError(f"{task} is not MuJoCo-backed: it has no scene to replay and render")
        self.action_dim = self.env.task.action_dim
        self.name = self.env.task_name
        sim = self.env._mujoco_slot(0).sim
        self.model, self.data = sim.model, sim.data
        #: the model's own cameras, by name: what a renderer shows for "top" and "overview"
        self.camera_names = [self.model.camera(i).name for i in range(self.model.ncam)]

    def variant_by_id(self, vid: int):
        return self.env.task.variant_by_id(vid)

    def reset(self, variant, seed: int) -> None:
        self.env.reset(
            TensorDict(
                {
                    keys.RESET: torch.ones(1, 1, dtype=torch.bool),
                    keys.RESET_SEED: torch.tensor([int(seed)]),
                    keys.RESET_VARIANT: torch.tensor([int(variant.id)]),
                },
                batch_size=[1],
            )
        )

    def get_state(self) -> np.ndarray:
        return self.env.get_state(0)

    def set_state(self, state: np.ndarray) -> None:
        self.env.set_state(0, state)

    def state(self) -> np.ndarray:
        return self.env._obs[0].numpy().copy()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, bool, bool, bool]:
        td = self.env.step(
            TensorDict({"action": torch.as_tensor(np.asarray(action, dtype=np.float32)).reshape(1, -1)}, batch_size=[1])
        )["next"]
        return (td[keys.STATE][0].numpy(), bool(td["terminated"].any()), bool(td["truncated"].any()), bool(td["success"].any()))
