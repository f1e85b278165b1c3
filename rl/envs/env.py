"""The tasks as batched torchrl environments in joint space, and the pose-to-joint transform.

``TaskEnv`` steps ``num_envs`` independent simulations inside one ``step`` call. torchrl's
per-step overhead is large next to one MuJoCo control step (ANCHORS: ~2,000 steps/s through
``GymEnv.rollout`` against ~15,000 raw), so batching inside the step is what lets collection
keep up with the physics.

Resets may be partial: pass ``"_reset"`` ``[B, 1]`` and, optionally, ``"reset_seed"`` ``[B]``
and ``"reset_variant"`` ``[B]`` (variant ids) in the reset TensorDict to choose exactly which
initial state each slot starts from, which is what paired evaluation needs. The request reaches
the simulator through any torchrl transform (it is declared in the ``state_spec``), and the reset
output reports the seed and variant every slot started from (:mod:`rl.envs.specs`).

Steps may be partial too: ``"step_mask"`` ``[B, 1]`` (bool) in the step TensorDict steps only
the marked slots; the others are held (no physics, no DIK, zero reward, no done flags, their
observation unchanged). The rollout runner marks slots whose episode has ended and that have
no episode left to start, so the tail of a collection costs no physics. Slots are independent
simulations and DIK solves rows independently, so the stepped slots are bit-identical either way.
"""

from __future__ import annotations

import mujoco
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase, Transform, TransformedEnv

from rl import keys
from rl.envs.gym_env import is_gym_task, make_gym_env
from rl.envs.gym_names import family_reward
from rl.envs.registry import task_class
from rl.envs.sim import DIVERGENCE_WARNINGS, TaskSim
from rl.envs.specs import done_spec, parse_reset_request, start_request_spec, step_mask
from rl.robot.dik import DIKConfig, DifferentialIK
from rl.robot.kinematics import DualArmKinematics


class TaskEnv(EnvBase):
    """``num_envs`` simulations of one task, stepped with 12D joint commands ``"action"``."""

    batch_locked = True

    def __init__(
        self,
        task: str | type[TaskSim],
        num_envs: int = 1,
        variant_set: str = "seen",
        shaped_reward: bool = False,
        seed: int = 0,
        device: str = "cpu",
    ):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        cls = task_class(task) if isinstance(task, str) else task
        self.task_cls = cls
        self.variant_set = variant_set
        self.variants = cls.variants(variant_set)
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.sims: list[TaskSim] = [cls(shaped_reward=shaped_reward) for _ in range(num_envs)]
        self.kin = DualArmKinematics(self.sims[0].model)
        b, s = num_envs, cls.state_dim()
        lo = torch.as_tensor(self.sims[0].index.lower, dtype=torch.float32)
        hi = torch.as_tensor(self.sims[0].index.upper, dtype=torch.float32)
        self.observation_spec = Composite(
            observation=Composite(
                state=Unbounded(shape=(b, s)),
                pose=Unbounded(shape=(b, keys.POSE_DIM)),
                joints=Unbounded(shape=(b, 12)),  # measured joints may sit just past soft limits
                shape=(b,),
            ),
            success=Categorical(2, shape=(b, 1), dtype=torch.bool),
            shape=(b,),
        )
        self.action_spec = Bounded(lo.expand(b, 12), hi.expand(b, 12), shape=(b, 12))
        self.reward_spec = Unbounded(shape=(b, 1))
        self.full_done_spec = done_spec(b)
        self.state_spec = start_request_spec(b)
        self._rng = np.random.default_rng(seed)
        # the start of every slot's current episode, written back by every reset
        self._start_seed = torch.zeros(b, dtype=torch.int64)
        self._start_variant = torch.full((b,), self.variants[0].id, dtype=torch.int64)
        self._state_dim = s
        self._lower, self._upper = self.sims[0].index.lower, self.sims[0].index.upper
        self._state_starts_with_joints = cls.state is TaskSim.state and cls.state_layout[0] == ("joints", 12)
        # tasks with a batched state (fixed model size) take the vectorised observation path
        self._batch_state = cls.batch_state.__func__ is not TaskSim.batch_state.__func__
        self._sites = self.sims[0].index.tool_sites
        # ... and, with a batched outcome and no physics hooks, the batched step
        s0 = self.sims[0]
        self._batch_step = (
            self._batch_state
            and cls.batch_outcome.__func__ is not TaskSim.batch_outcome.__func__
            and not s0._has_before_physics
            and not s0._has_after_physics
        )

    # ------------------------------------------------------------------ helpers
    @property
    def num_envs(self) -> int:
        return self.batch_size[0]

    def _observation(self) -> TensorDict:
        # The pose is read off MuJoCo's tool-site poses (current after every step, reset and
        # set_state), which equal the torch FK of the joints to ~1e-15 (tested), so no FK here.
        if self._batch_state:  # one copy of each MjData array per sim, the maths batched
            qpos, qvel, sxpos, sxmat = self._data_buffers()
            for i, sim in enumerate(self.sims):
                d = sim.data
                qpos[i], qvel[i], sxpos[i], sxmat[i] = d.qpos, d.qvel, d.site_xpos, d.site_xmat
            return self._observation_of(qpos, qvel, sxpos, sxmat)
        b = self.num_envs
        xpos, xmat = np.empty((b, 2, 3)), np.empty((b, 2, 9))
        state = np.empty((b, self._state_dim))
        for i, sim in enumerate(self.sims):
            d, sites = sim.data, sim.index.tool_sites
            state[i] = sim.state()
            xpos[i] = d.site_xpos[sites]
            xmat[i] = d.site_xmat[sites]
        return self._observation_from_state(state, xpos, xmat)

    def _data_buffers(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Empty ``qpos [B, nq]``, ``qvel [B, nv]``, ``site_xpos [B, nsite, 3]``, ``site_xmat [B, nsite, 9]``."""
        b, m = self.num_envs, self.sims[0].model
        return np.empty((b, m.nq)), np.empty((b, m.nv)), np.empty((b, m.nsite, 3)), np.empty((b, m.nsite, 9))

    def _observation_of(self, qpos: np.ndarray, qvel: np.ndarray, sxpos: np.ndarray, sxmat: np.ndarray) -> TensorDict:
        """The observation from the sims' stacked MjData arrays (tasks with a batched state)."""
        state = self.task_cls.batch_state(self.sims, qpos, qvel, sxpos)
        return self._observation_from_state(state, sxpos[:, self._sites], sxmat[:, self._sites])

    def _observation_from_state(self, state: np.ndarray, xpos: np.ndarray, xmat: np.ndarray) -> TensorDict:
        if self._state_starts_with_joints:  # TaskSim.state(): the joints are its first 12 values
            joints = state[:, :12]
        else:
            joints = np.stack([sim.joints() for sim in self.sims])
        pose = self.kin.pose_from_sites(xpos, xmat, joints[:, [5, 11]])
        obs = TensorDict(
            {
                "state": torch.from_numpy(state.astype(np.float32)),
                "pose": torch.from_numpy(pose.astype(np.float32)),
                "joints": torch.from_numpy(joints.astype(np.float32)),
            },
            batch_size=self.batch_size,
        )
        return TensorDict({keys.OBS: obs}, batch_size=self.batch_size)

    def get_state(self, i: int) -> np.ndarray:
        return self.sims[i].get_state()

    def set_state(self, i: int, state: np.ndarray) -> None:
        self.sims[i].set_state(state)

    def observation(self) -> TensorDict:
        """The current observation of every slot (no stepping)."""
        return self._observation()

    # ------------------------------------------------------------------ EnvBase
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        b = self.num_envs
        mask, seeds, variants = parse_reset_request(tensordict, b)
        for i in torch.nonzero(mask).flatten().tolist():
            seed = int(seeds[i]) if seeds is not None else int(self._rng.integers(2**31))
            if variants is not None:
                variant = self.task_cls.variant_by_id(int(variants[i]))
            else:
                variant = self.variants[int(self._rng.integers(len(self.variants)))]
            self.sims[i].reset(variant, seed)
            self._start_seed[i], self._start_variant[i] = seed, variant.id
        out = self._observation()
        out.set(keys.RESET_SEED, self._start_seed.clone())
        out.set(keys.RESET_VARIANT, self._start_variant.clone())
        false = torch.zeros(b, 1, dtype=torch.bool)
        out.update({"done": false.clone(), "terminated": false.clone(), "truncated": false.clone(), "success": false.clone()})
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action")
        if action.shape != (self.num_envs, 12):
            raise ValueError(f"action must be [{self.num_envs}, 12] joint commands, got {tuple(action.shape)}")
        cmd = action.detach().to(torch.float64).cpu().numpy()
        if not np.isfinite(cmd).all():
            raise ValueError("action contains NaN or inf; refusing to send it to the actuators")
        cmd = np.clip(cmd, self._lower, self._upper)  # what TaskSim.step does per slot, once for all
        b = self.num_envs
        active = step_mask(tensordict, b)
        if self._batch_step:
            reward, flags, out = self._step_batched(cmd, active)
        else:
            reward = np.zeros((b, 1), np.float32)
            flags = np.zeros((b, 3), bool)  # terminated, truncated, success
            for i, sim in enumerate(self.sims):
                if active is not None and not active[i]:
                    continue  # held: not stepped, zero reward, no flags
                r, term, trunc, succ = sim.step_clipped(cmd[i])
                reward[i, 0] = r
                flags[i] = (term, trunc, succ)
            out = self._observation()
        term = torch.from_numpy(flags[:, 0:1].copy())
        trunc = torch.from_numpy(flags[:, 1:2].copy())
        out.update(
            {
                "reward": torch.from_numpy(reward),
                "terminated": term,
                "truncated": trunc,
                "done": term | trunc,
                "success": torch.from_numpy(flags[:, 2:3].copy()),
            }
        )
        return out

    def _step_batched(self, cmd: np.ndarray, active: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, TensorDict]:
        """:meth:`TaskSim.step_clipped` for every active slot, its bookkeeping batched.

        One pass over the sims does only what must be per sim (the command, ``mj_step``,
        ``mj_kinematics``, copies of the MjData arrays the observation and the checks read); the
        divergence check, success, failure and the rewards are then array operations, each
        bit-identical to the per-sim step's (:meth:`TaskSim.batch_outcome`, :meth:`TaskSim.too_fast`).
        Returns ``reward [B, 1]`` float32, ``flags [B, 3]`` (terminated, truncated, success) and
        the observation.
        """
        b, sims = self.num_envs, self.sims
        stepped = np.ones(b, dtype=bool) if active is None else active
        qpos, qvel, sxpos, sxmat = self._data_buffers()
        nwarn = sims[0]._warnings.shape[0]
        warn_before, warn_after = np.zeros((b, nwarn), np.int32), np.zeros((b, nwarn), np.int32)
        prior = [(False, False, 0)] * b  # (unstable, succeeded, t) of each slot after its step
        step, kinematics = mujoco.mj_step, mujoco.mj_kinematics
        for i, (sim, go) in enumerate(zip(sims, stepped.tolist())):
            d = sim.data
            if go:
                w = sim._warnings
                warn_before[i] = w
                d.ctrl[sim._ctrl] = cmd[i]
                step(sim.model, d, nstep=sim.substeps)
                kinematics(sim.model, d)  # site poses at the current qpos, as after set_state
                warn_after[i] = w
                sim.t += 1
                prior[i] = (sim.unstable, sim._succeeded, sim.t)
            qpos[i], qvel[i], sxpos[i], sxmat[i] = d.qpos, d.qvel, d.site_xpos, d.site_xmat
        was_unstable, had_succeeded, t = (np.array(column) for column in zip(*prior))
        # as TaskSim.step_clipped: a MuJoCo reset (a new divergence warning) or a speed over the
        # task's bounds makes the episode void
        bad = DIVERGENCE_WARNINGS
        diverged = warn_after[:, bad].sum(1, dtype=np.int64) > warn_before[:, bad].sum(1, dtype=np.int64)
        unstable = stepped & (was_unstable | diverged | TaskSim.too_fast(qvel, sims[0]._inv_speed_limit_sq))
        success, failure = self.task_cls.batch_outcome(sims, qpos)
        success = stepped & success & ~unstable
        first = success & ~had_succeeded
        reward64 = first.astype(np.float64)
        for i in np.flatnonzero(unstable & ~was_unstable).tolist():
            sims[i].unstable = True
        for i in np.flatnonzero(first).tolist():
            sims[i]._succeeded = True
        if sims[0].shaped_reward:
            for i in np.flatnonzero(stepped).tolist():
                reward64[i] += sims[i].shaped_term()
        terminated = success | unstable | (stepped & failure)
        truncated = stepped & ~terminated & (t >= self.task_cls.max_steps)
        flags = np.stack([terminated, truncated, success], 1)
        return reward64.astype(np.float32)[:, None], flags, self._observation_of(qpos, qvel, sxpos, sxmat)

    def _set_seed(self, seed: int | None) -> None:
        self._rng = np.random.default_rng(seed)


class PoseToJoint(Transform):
    """Inverse transform: 16D camera-frame pose targets ``"pose_action"`` to 12D joint ``"action"``.

    Every policy acts in pose space through this transform and every task stays in joint space.
    The joint command and the DIK residual of each step come back in the step's ``"next"``
    TensorDict (``joint_command``, ``dik_position_error``, ``dik_orientation_error``), so
    collectors can log them (torchrl steps a copy of the input, so they cannot go there).
    Non-finite targets never reach the actuators: the row holds its current joints and the
    event is counted in ``nonfinite_count``.
    """

    def __init__(self, ik: DifferentialIK | None = None, pose_key: str = keys.POSE_ACTION):
        super().__init__(in_keys=[], out_keys=[], in_keys_inv=[pose_key], out_keys_inv=["action"])
        self.ik = ik if ik is not None else DifferentialIK(config=DIKConfig(on_nonfinite="hold"))
        self.pose_key = pose_key
        self.nonfinite_count = 0
        self._last: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.pose_key not in tensordict.keys():
            return tensordict  # a joint action was given directly
        pose = tensordict.get(self.pose_key)
        joints = tensordict.get(keys.JOINTS)
        mask = step_mask(tensordict, joints.shape[0]) if joints.dim() == 2 else None
        if mask is None:
            res = self.ik.solve(pose, joints)
            self.nonfinite_count += int(res.nonfinite.sum())
            action = res.joints.to(torch.float32)
            pos_err, ori_err = res.position_error.to(torch.float32), res.orientation_error.to(torch.float32)
        else:  # held slots are not stepped: no DIK for them, they command their current joints
            rows = torch.from_numpy(mask)
            res = self.ik.solve(pose[rows], joints[rows])
            self.nonfinite_count += int(res.nonfinite.sum())
            action = joints.to(torch.float32).clone()
            action[rows] = res.joints.to(torch.float32)
            pos_err = torch.zeros(joints.shape[0], 2)
            ori_err = torch.zeros(joints.shape[0], 2)
            pos_err[rows] = res.position_error.to(torch.float32)
            ori_err[rows] = res.orientation_error.to(torch.float32)
        tensordict.set("action", action)
        self._last = (action, pos_err, ori_err)
        return tensordict

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        if self._last is not None:
            action, pos_err, ori_err = self._last
        else:  # stepped with joint actions directly: zero residual
            action = tensordict.get("action")
            pos_err = ori_err = torch.zeros(*action.shape[:-1], 2)
        next_tensordict.set(keys.JOINT_COMMAND, action)
        next_tensordict.set(keys.DIK_POSITION_ERROR, pos_err)
        next_tensordict.set(keys.DIK_ORIENTATION_ERROR, ori_err)
        self._last = None
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        b = tensordict_reset.batch_size
        tensordict_reset.set(keys.JOINT_COMMAND, tensordict_reset.get(keys.JOINTS).clone())
        tensordict_reset.set(keys.DIK_POSITION_ERROR, torch.zeros(*b, 2))
        tensordict_reset.set(keys.DIK_ORIENTATION_ERROR, torch.zeros(*b, 2))
        return tensordict_reset

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        b = observation_spec.shape
        observation_spec[keys.JOINT_COMMAND] = Unbounded(shape=(*b, 12))
        observation_spec[keys.DIK_POSITION_ERROR] = Unbounded(shape=(*b, 2))
        observation_spec[keys.DIK_ORIENTATION_ERROR] = Unbounded(shape=(*b, 2))
        return observation_spec

    def transform_input_spec(self, input_spec: Composite) -> Composite:
        action = input_spec["full_action_spec", "action"]
        input_spec["full_action_spec", self.pose_key] = Unbounded(shape=(*action.shape[:-1], keys.POSE_DIM), device=action.device)
        return input_spec


def make_env(task: str, num_envs: int = 1, variant_set: str = "seen", shaped_reward: bool = False, seed: int = 0, **gym_kwargs):
    """A task env with the pose-to-joint transform: step it with ``"pose_action"`` [B, 16].

    ``task="gym:<id>"`` (or ``"gym"`` with ``gym_id=<id>``; optional ``max_episode_steps``) gives a
    :class:`~rl.envs.gym_env.GymTaskEnv` instead: no transform, step it with ``"action"`` [B, A].
    """
    if is_gym_task(task):
        return make_gym_env(task, num_envs, variant_set, seed, shaped_reward=family_reward(task, shaped_reward), **gym_kwargs)
    if gym_kwargs:
        raise TypeError(f"make_env got {sorted(gym_kwargs)}, which only gym tasks ('gym:<id>') take")

    return TransformedEnv(TaskEnv(task, num_envs, variant_set, shaped_reward, seed), PoseToJoint())
