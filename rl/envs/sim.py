"""One simulated task instance: a MuJoCo model of the robot plus task objects, in joint space.

A :class:`TaskSim` owns one ``MjModel``/``MjData`` pair. It is stepped with 12D joint position
commands at the control rate (``substeps`` physics steps per control step), reports a flat task
state, a sparse success reward, and can save and restore its whole simulation exactly
(:meth:`get_state` / :meth:`set_state`), which is what branched evaluation relies on.

Batching, torchrl specs and the pose-to-joint path live in :mod:`rl.envs.env`; this module is
plain numpy + MuJoCo so that it stays cheap and picklable.
"""

from __future__ import annotations

import copy
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import ClassVar

import mujoco
import numpy as np

from rl.robot.model import RobotIndex, load_model

# What mj_getState must capture for a continuation to match bit for bit: positions, velocities,
# actuator activations, controls, the solver warm start, mocap poses and equality activations.
_MJ_STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION
_COMPILED: dict[tuple, mujoco.MjModel] = {}  # (task class, scene MJCF) -> compiled model, see TaskSim._compile
# the warnings MuJoCo raises when it resets a diverged simulation
_BADQACC, _BADQVEL, _BADQPOS = (
    int(mujoco.mjtWarning.mjWARN_BADQACC),
    int(mujoco.mjtWarning.mjWARN_BADQVEL),
    int(mujoco.mjtWarning.mjWARN_BADQPOS),
)
DIVERGENCE_WARNINGS = np.array([_BADQACC, _BADQVEL, _BADQPOS])  # their indices in MjData.warning


def restore_physics(model: mujoco.MjModel, data: mujoco.MjData, physics: np.ndarray, spec: int) -> None:
    """``mj_setState`` of a saved state, then ``mj_forward`` for what derives from it (contacts,
    sensors, site poses). MuJoCo 3 overwrites the solver's warm start in ``mj_forward`` (MuJoCo 4
    does not), so the saved state is set once more after it: the next step starts where the saved one did."""
    mujoco.mj_setState(model, data, physics, spec)
    mujoco.mj_forward(model, data)
    mujoco.mj_setState(model, data, physics, spec)


@dataclass(frozen=True)
class Variant:
    """A task variant: an id, the split it belongs to, and its physical parameters."""

    id: int
    split: str  # "seen" | "unseen"
    params: dict[str, float] = field(default_factory=dict)


class TaskSim(ABC):
    """Base class of the simulated tasks. Subclasses define the scene, state, success and reset.

    Reward: ``1`` on the control step where the task first succeeds (the episode then
    terminates), else ``0``; with ``shaped_reward=True`` a dense task-specific term is added.
    """

    name: ClassVar[str]
    control_hz: ClassVar[float] = 30.0
    max_steps: ClassVar[int] = 150
    #: a translational (m/s) or rotational (rad/s) joint speed above these means the solver blew
    #: up without a NaN. MuJoCo itself only flags |qvel| > 1e10; the blow-ups seen here (a
    #: squeezed cube under ``implicitfast``) launched the cube at 1e3-1e6 m/s, while real motions
    #: of these scenes stay far below (measured peaks: see docs/architecture.md, "Integrator").
    max_linear_speed: ClassVar[float] = 20.0
    max_angular_speed: ClassVar[float] = 1000.0
    #: every robot task has a binary success (evaluation reports success rates and oracles for it)
    has_success: ClassVar[bool] = True
    #: named blocks of the flat ``("observation", "state")`` vector, in order
    state_layout: ClassVar[tuple[tuple[str, int], ...]]

    def __init__(self, shaped_reward: bool = False):
        self.shaped_reward = shaped_reward
        self.model = self._compile(self.initial_variant())
        self.data = mujoco.MjData(self.model)
        self.index = RobotIndex.from_model(self.model)
        self.substeps = max(1, round(1.0 / (self.control_hz * self.model.opt.timestep)))
        self.variant: Variant = self.initial_variant()
        self.t = 0
        self._succeeded = False
        self.unstable = False
        c = self.index.ctrl  # a slice where the robot's actuators are contiguous (they are: it comes first)
        self._ctrl = slice(int(c[0]), int(c[0]) + len(c)) if np.array_equal(c, np.arange(c[0], c[0] + len(c))) else c
        self._bind_data()
        cls = type(self)  # the physics hooks are called only where a task overrides them
        self._has_before_physics = cls._before_physics is not TaskSim._before_physics
        self._has_after_physics = cls._after_physics is not TaskSim._after_physics

    # ----------------------------------------------------------------- to implement
    @classmethod
    @abstractmethod
    def variants(cls, split: str) -> list[Variant]:
        """The task's variants of a split ("seen" or "unseen"); the two never overlap."""

    @classmethod
    def _variants_from_table(
        cls, split: str, seen: list[tuple], unseen: list[tuple], names: tuple[str, ...], unseen_base: int = 100
    ) -> list[Variant]:
        """Variants of ``split`` from parameter rows: seen ids from 0, unseen ids from ``unseen_base``."""
        table = {"seen": (0, seen), "unseen": (unseen_base, unseen)}
        if split not in table:
            raise ValueError(f"variant split must be 'seen' or 'unseen', got {split!r}")
        base, rows = table[split]
        return [Variant(base + i, split, dict(zip(names, row))) for i, row in enumerate(rows)]

    @classmethod
    def initial_variant(cls) -> Variant:
        return cls.variants("seen")[0]

    @abstractmethod
    def scene_xml(self, variant: Variant) -> str:
        """Task MJCF sections to add to the robot scene (see :func:`rl.robot.model.scene_xml`)."""

    @abstractmethod
    def _reset_task(self, rng: np.random.Generator) -> None:
        """Place objects and the robot for a new episode (``data`` already reset to defaults)."""

    @abstractmethod
    def task_state(self) -> np.ndarray:
        """Task-specific part of the state (object poses, sizes, ...), float64."""

    @abstractmethod
    def is_success(self) -> bool: ...

    def is_failure(self) -> bool:
        """The episode cannot succeed any more (e.g. the object fell off the table)."""
        return False

    def shaped_term(self) -> float:
        return 0.0

    def task_extra_state(self) -> np.ndarray:
        """Task bookkeeping outside MuJoCo's state that ``set_state`` must restore."""
        return np.zeros(0)

    def set_task_extra_state(self, extra: np.ndarray) -> None:
        pass

    def _apply_variant_params(self, variant: Variant) -> None:
        """Write a variant's parameters into the compiled model, when no recompile is needed."""

    def _needs_recompile(self, old: Variant, new: Variant) -> bool:
        return False

    # ----------------------------------------------------------------- machinery
    def _compile(self, variant: Variant) -> mujoco.MjModel:
        # Compiling the scene costs ~3 ms; a batched env builds hundreds of identical ones, so
        # each is a copy of one compiled model (a full copy: instances write variant fields).
        xml = self.scene_xml(variant)
        key = (type(self), xml)
        if key not in _COMPILED:
            _COMPILED[key] = load_model(xml, model_name=self.name)
        return copy.copy(_COMPILED[key])

    @classmethod
    def variant_by_id(cls, vid: int) -> Variant:
        for split in ("seen", "unseen"):
            for v in cls.variants(split):
                if v.id == vid:
                    return v
        raise ValueError(
            f"{cls.name} has no variant {vid}; seen ids {[v.id for v in cls.variants('seen')]}, "
            f"unseen ids {[v.id for v in cls.variants('unseen')]}"
        )

    @classmethod
    def state_dim(cls) -> int:
        return sum(n for _, n in cls.state_layout)

    def set_variant(self, variant: Variant) -> None:
        if variant.id != self.variant.id:
            if self._needs_recompile(self.variant, variant):
                self.model = self._compile(variant)
                self.data = mujoco.MjData(self.model)
                self._bind_data()
            self._apply_variant_params(variant)
            self.variant = variant

    def reset(self, variant: Variant, seed: int) -> None:
        """Start a new episode of ``variant``; all randomness comes from ``seed``."""
        self.set_variant(variant)
        self._apply_variant_params(variant)
        mujoco.mj_resetData(self.model, self.data)
        self.t = 0
        self._succeeded = False
        self.unstable = False
        self._reset_task(np.random.default_rng(seed))
        self.data.ctrl[self.index.ctrl] = self.joints()
        mujoco.mj_forward(self.model, self.data)

    def joints(self) -> np.ndarray:
        return self.data.qpos[self.index.qpos].copy()

    def joint_velocities(self) -> np.ndarray:
        return self.data.qvel[self.index.qvel].copy()

    @classmethod
    def batch_state(cls, sims: list["TaskSim"], qpos: np.ndarray, qvel: np.ndarray, site_xpos: np.ndarray) -> np.ndarray | None:
        """``np.stack([s.state() for s in sims])`` from the sims' stacked ``qpos [B, nq]``,
        ``qvel [B, nv]`` and ``site_xpos [B, nsite, 3]`` (a fast path for batched envs; tasks
        whose model size never changes may implement it, bit-identical to :meth:`state`).
        ``None``: not implemented, the env calls :meth:`state` per sim."""
        return None

    @classmethod
    def batch_outcome(cls, sims: list["TaskSim"], qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """``[s.is_success() for s in sims]`` and ``[s.is_failure() for s in sims]`` (bool ``[B]``
        each) from the sims' stacked ``qpos [B, nq]``, bit-identical to the per-sim methods: with
        :meth:`batch_state`, what lets a batched env step its sims without per-sim Python
        bookkeeping (:meth:`rl.envs.env.TaskEnv._step`). ``None``: not implemented."""
        return None

    def state(self) -> np.ndarray:
        """The flat state: joints, joint velocities, task part, time fraction (layout: ``state_layout``)."""
        d = self.data
        return np.concatenate([d.qpos[self.index.qpos], d.qvel[self.index.qvel], self.task_state(), (self.t / self.max_steps,)])

    def step(self, command: np.ndarray) -> tuple[float, bool, bool, bool]:
        """Apply a 12D joint command for one control step; returns ``(reward, terminated, truncated, success)``."""
        cmd = np.asarray(command, dtype=np.float64)
        if cmd.shape != (12,) or not np.all(np.isfinite(cmd)):
            raise ValueError(f"joint command must be 12 finite values; got shape {cmd.shape}, finite={np.isfinite(cmd).all()}")
        return self.step_clipped(np.clip(cmd, self.index.lower, self.index.upper))

    def step_clipped(self, cmd: np.ndarray) -> tuple[float, bool, bool, bool]:
        """:meth:`step` for a command already checked finite and clipped to the joint limits
        (what the batched env does once for all its slots)."""
        model, data = self.model, self.data
        data.ctrl[self._ctrl] = cmd
        if self._has_before_physics:
            self._before_physics()
        bad_before = self._divergence_count()
        mujoco.mj_step(model, data, nstep=self.substeps)
        mujoco.mj_kinematics(model, data)  # site poses at the current qpos, as after set_state
        # MuJoCo resets the state when the solver diverges; an episode that did so is void, so it
        # ends here as a failure instead of going on from a teleported state. So does one whose
        # solver blew up short of MuJoCo's own bound (max_linear_speed, max_angular_speed).
        # Σ (v_i / limit_i)² bounds max |v_i| / limit_i from above (one dot product, half the
        # cost of abs-max): it never misses a joint over its limit, and the combinations it
        # could flag besides lie far above every speed seen in normal episodes
        qvel = data.qvel
        if self._divergence_count() > bad_before or not qvel.dot(self._inv_speed_limit_sq * qvel) <= 1.0:
            self.unstable = True
        if self._has_after_physics:
            self._after_physics()
        self.t += 1
        success = self.is_success() and not self.unstable
        first = success and not self._succeeded
        self._succeeded = self._succeeded or success
        reward = 1.0 if first else 0.0
        if self.shaped_reward:
            reward += self.shaped_term()
        terminated = success or self.unstable or self.is_failure()
        truncated = (not terminated) and self.t >= self.max_steps
        return reward, terminated, truncated, success

    @staticmethod
    def too_fast(qvel: np.ndarray, inv_speed_limit_sq: np.ndarray) -> np.ndarray:
        """Rows of ``qvel [B, nv]`` that :meth:`step_clipped` flags as a blow-up: ``not
        Σ_i inv_i v_i² <= 1`` (NaN included), bool ``[B]``.

        One batched sum, then the exact per-row ``dot`` of :meth:`step_clipped` wherever the sum
        lies within 1e-9 of the bound: the two differ by rounding only (≤ nv·eps relative, a sum
        of non-negative terms), so every row gets the very flag the per-sim step gives it.
        """
        weighted = inv_speed_limit_sq * qvel
        total = np.einsum("ij,ij->i", qvel, weighted)
        for i in np.flatnonzero(np.abs(total - 1.0) <= 1e-9).tolist():
            total[i] = qvel[i].dot(weighted[i])
        return ~(total <= 1.0)

    def _bind_data(self) -> None:
        """Per-``MjData`` caches read on every step: the warning counters (a view) and the
        squared inverse speed limit per degree of freedom (free joints' first three and slide
        joints translate, the rest rotate)."""
        model = self.model
        limit = np.full(model.nv, self.max_angular_speed)
        for j in range(model.njnt):
            adr, kind = int(model.jnt_dofadr[j]), int(model.jnt_type[j])
            if kind == mujoco.mjtJoint.mjJNT_FREE:
                limit[adr : adr + 3] = self.max_linear_speed
            elif kind == mujoco.mjtJoint.mjJNT_SLIDE:
                limit[adr] = self.max_linear_speed
        self._inv_speed_limit_sq = 1.0 / limit**2
        self._warnings = self.data.warning.number

    def _divergence_count(self) -> int:
        w = self._warnings
        return int(w[_BADQACC] + w[_BADQVEL] + w[_BADQPOS])

    def _before_physics(self) -> None:
        """Hook for tasks that act between control steps (e.g. attaching a grasped cloth vertex)."""

    def _after_physics(self) -> None:
        pass

    def get_state(self) -> np.ndarray:
        """Everything needed to continue this episode exactly: variant, time, task extras, physics."""
        n = mujoco.mj_stateSize(self.model, _MJ_STATE_SPEC)
        phys = np.empty(n)
        mujoco.mj_getState(self.model, self.data, phys, _MJ_STATE_SPEC)
        extra = self.task_extra_state()
        head = np.array(
            [self.variant.id, self.t, float(self._succeeded) + 2.0 * float(self.unstable), extra.size], dtype=np.float64
        )
        return np.concatenate([head, extra, phys])

    def set_state(self, state: np.ndarray) -> None:
        state = np.asarray(state, dtype=np.float64)
        if state.ndim != 1 or state.size < 4:
            raise ValueError(f"not a {self.name} state vector (got shape {state.shape})")
        vid, t, succ, n_extra = state[:4]
        self.set_variant(self.variant_by_id(int(vid)))
        n_extra = int(n_extra)
        phys = state[4 + n_extra :]
        expected = mujoco.mj_stateSize(self.model, _MJ_STATE_SPEC)
        if phys.size != expected:
            raise ValueError(f"{self.name} state has {phys.size} physics values, model expects {expected}")
        self.set_task_extra_state(state[4 : 4 + n_extra])
        restore_physics(self.model, self.data, phys, _MJ_STATE_SPEC)
        self.t = int(t)
        self._succeeded = bool(int(succ) & 1)
        self.unstable = bool(int(succ) & 2)
