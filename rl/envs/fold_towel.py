"""``fold_towel``: both arms grasp the two near corners of a cloth and fold them onto the far corners.

Scene
-----
A MuJoCo flex cloth (``flexcomp`` grid of ``GRID`` vertices, every vertex a body with three
world-aligned slide joints) lies flat on the table between the arms, its near edge towards the
robots. The grid's first axis runs along world x (width), the second along world y (length);
MuJoCo numbers the vertex bodies with the second axis fastest, so vertex ``(i, j)`` is body
``cloth_{i * ny + j}`` and the corners are

    near-left  (0, 0)        far-left  (0, ny-1)
    near-right (nx-1, 0)     far-right (nx-1, ny-1)

The cloth keeps its shape with flex *edge equality* constraints (inextensible edges; the
constraint's ``solref`` time constant sets how stretchy it is) plus passive edge damping. MuJoCo
4 no longer integrates 2D flex ``<elasticity>`` implicitly under the ``implicit``/``implicitfast``
integrator (it demands ``discrete`` or a small-step ``Euler``), and in a quick test on this scene
``discrete`` with shell elasticity stepped about 2.5x slower than edge equalities (1,300 vs 3,400
``mj_step``/s), so the cloth has no bending stiffness: a limp towel. The cloth collides only with
an invisible plane at the table surface (``contype``/``conaffinity`` 2): vertex-vs-plane contacts
are one per vertex, whereas triangle-vs-box contacts were about three per element and cost 1.7x
the time. The cloth does not collide with itself (the folded layer lies in the plane of the one
below; the corner-based success check does not mind) nor with the fingers (the grasp is the
attachment below), and whether it has left the table is decided geometrically
(:meth:`FoldTowelSim.is_failure`). The whole model (robot + 8x8 cloth) steps at about 3,000-3,500
``mj_step``/s on one core here, against about 60,000 for ``lift_cube``.

Grasp model
-----------
Attach-on-grasp through ``connect`` equalities welded to the gripper body, one per (arm,
corner) pair (8 in all, inactive at compile time, toggled through ``data.eq_active``):

* An arm is *armed* while its gripper is open (opening ``g > OPEN_THRESHOLD``).
* When an armed arm's measured opening falls below ``CLOSE_THRESHOLD`` it disarms, and if its
  tool site is then within ``CAPTURE_RADIUS_XY`` (horizontal) and ``CAPTURE_HEIGHT`` (above)
  of a corner vertex that the other arm does not hold, the nearest such corner is attached: the
  equality's anchors are written into ``model.eq_data`` at that moment (vertex body origin on
  one side, the vertex's current position in the gripper body's frame on the other), so the
  corner is held where it was pinched, with no jump. A gripper that closes on nothing must open
  again before it can grasp.
* When the opening rises above ``OPEN_THRESHOLD`` the corner is released.

Why this model: friction grasps of a thin flex with two parallel pads are fragile and costly
(cloth-finger contacts, self-collision), while a welded attachment is cheap, deterministic and
makes success depend on what the policy controls (where it closes, how it carries, where it
lets go). Welding to the gripper body rather than driving mocap grasp points keeps the corner
exactly on the tool at every physics substep (a mocap body moved once per control step lags by
one step and jumps) and keeps the whole grasp inside MuJoCo's constraint solver. A ``connect``
equality keeps the anchor offsets computed at compile time, which is why both anchors are
rewritten on attach. The bookkeeping (held corner per arm, armed flags, the anchors written,
``eq_active``) round-trips through :meth:`task_extra_state` / :meth:`set_task_extra_state`.

Success and failure
-------------------
Success: both grippers released, each near corner within ``SUCCESS_TOL_M`` (3D) of its far
corner on the same side and resting low (``z < REST_HEIGHT_M``), and the cloth on the table.
Failure: any vertex off the table top or below it, or the whole cloth lifted off the table.

Variants vary cloth width, length and mass (these recompile; compiled models are cached per
compile key at class level and copied per instance), and stretchiness (the edge equality's
``solref`` time constant), edge damping and friction (written into the compiled model). Each
episode adds a random translation and yaw of the cloth from the seed.
"""

from __future__ import annotations

import copy
from typing import ClassVar

import mujoco
import numpy as np

from rl.envs.sim import TaskSim, Variant
from rl.robot.model import ARMS, HOME_JOINTS, load_model

GRID = (8, 8)  # vertices along world x (width) and y (length)
CLOTH_CENTER = (0.0, -0.185)  # world xy of the cloth centre before the per-episode offset
VERTEX_RADIUS = 0.002
TABLE_HALF = (0.5, 0.4)

POSE_JITTER_M = 0.01  # per-episode cloth translation, uniform in [-x, x] per axis
POSE_JITTER_YAW = 0.1  # rad, uniform in [-x, x]

OPEN_THRESHOLD = 0.6  # normalised gripper opening above which a held corner is released
CLOSE_THRESHOLD = 0.3  # below which an armed gripper grasps (if near a corner)
CAPTURE_RADIUS_XY = 0.015  # m, horizontal distance tool site -> corner vertex
CAPTURE_HEIGHT = 0.03  # m, the tool site may be at most this far above the vertex (and not below it - 5 mm)

SUCCESS_TOL_M = 0.03
REST_HEIGHT_M = 0.015
LIFTED_OFF_M = 0.03  # every vertex higher than this: the cloth left the table
BELOW_TABLE_M = (
    -0.01
)  # a vertex centre this far under the surface went through it (a dropped corner dips ~7 mm into the soft contact)

CORNER_NAMES = ("near_left", "near_right", "far_left", "far_right")
N_CORNERS = 4
_COMPILE_KEYS = ("width", "length", "mass")  # the rest is written into the compiled model


class FoldTowelSim(TaskSim):
    name = "fold_towel"
    max_steps = 180  # 6 s at 30 Hz: a clean fold takes about 2.2 s, a slow or re-grasped one 4-6 s
    state_layout = (
        ("joints", 12),
        ("joint_velocities", 12),
        ("corners", 12),  # near-left, near-right, far-left, far-right vertex positions (world)
        ("cloth_center", 3),  # mean of all vertex positions
        ("held", 2),  # per arm: 0 = nothing, else 1 + index of the held corner (order of "corners")
        ("cloth_size", 2),  # rest width (x) and length (y), m
        ("time", 1),
    )

    # (width m, length m, stretch = edge-equality solref time constant s, edge damping, mass kg, friction)
    _SEEN = [
        (0.22, 0.14, 0.010, 0.002, 0.05, 0.8),
        (0.20, 0.13, 0.016, 0.005, 0.04, 1.0),
        (0.24, 0.14, 0.008, 0.001, 0.06, 0.7),
        (0.22, 0.12, 0.012, 0.003, 0.03, 0.9),
        (0.20, 0.14, 0.005, 0.002, 0.07, 0.8),
        (0.24, 0.12, 0.006, 0.004, 0.05, 1.0),
    ]
    # interleave and extend the seen ranges
    _UNSEEN = [
        (0.21, 0.135, 0.014, 0.003, 0.045, 0.85),
        (0.23, 0.125, 0.009, 0.0015, 0.065, 0.75),
        (0.25, 0.145, 0.0045, 0.006, 0.08, 0.9),
        (0.19, 0.13, 0.020, 0.002, 0.035, 1.1),
    ]

    #: compiled models by compile key, shared by all instances of a process (copied before use)
    _MODEL_CACHE: ClassVar[dict[tuple, mujoco.MjModel]] = {}

    @classmethod
    def variants(cls, split: str) -> list[Variant]:
        names = ("width", "length", "stretch", "edge_damping", "mass", "friction")
        return cls._variants_from_table(split, cls._SEEN, cls._UNSEEN, names)

    # ------------------------------------------------------------------ model
    @staticmethod
    def _compile_key(variant: Variant) -> tuple:
        return tuple(float(variant.params[k]) for k in _COMPILE_KEYS)

    def scene_xml(self, variant: Variant) -> str:
        p = variant.params
        nx, ny = GRID
        sx, sy = p["width"] / (nx - 1), p["length"] / (ny - 1)
        corners = _corner_vertices()
        eqs = "\n".join(
            f'  <connect name="grasp_{arm}_{c}" body1="cloth_{v}" body2="{arm}_gripper_base" anchor="0 0 0" active="false"/>'
            for arm in ARMS
            for c, v in enumerate(corners)
        )
        return f"""
<default><default class="fold_cloth"><joint damping="0" armature="0"/></default></default>
<worldbody>
  <geom name="cloth_floor" type="plane" pos="0 0 0" size="{TABLE_HALF[0]} {TABLE_HALF[1]} 0.01" contype="2" conaffinity="2"
        friction="0.1 0.005 0.0001" rgba="0 0 0 0"/>
  <body name="cloth_root" childclass="fold_cloth">
    <flexcomp name="cloth" type="grid" count="{nx} {ny} 1" spacing="{sx} {sy} 0.01" pos="{CLOTH_CENTER[0]} {CLOTH_CENTER[1]} {VERTEX_RADIUS}"
              radius="{VERTEX_RADIUS}" dim="2" mass="{p["mass"]}" rgba="0.3 0.6 0.8 1">
      <contact contype="2" conaffinity="2" selfcollide="none" condim="3" solref="0.005 1" friction="{p["friction"]} 0.005 0.0001"/>
      <edge equality="true" solref="0.01 1" damping="{p["edge_damping"]}"/>
    </flexcomp>
  </body>
</worldbody>
<equality>
{eqs}
</equality>"""

    def _compile(self, variant: Variant) -> mujoco.MjModel:
        key = self._compile_key(variant)
        cache = type(self)._MODEL_CACHE
        if key not in cache:
            cache[key] = load_model(self.scene_xml(variant), model_name=self.name)
        return copy.copy(cache[key])  # a full copy: instances write eq_data and variant fields

    def _needs_recompile(self, old: Variant, new: Variant) -> bool:
        return self._compile_key(old) != self._compile_key(new)

    def __init__(self, shaped_reward: bool = False):
        super().__init__(shaped_reward)
        self.held = np.full(2, -1, dtype=np.int64)  # corner index per arm, -1 none
        self.armed = np.ones(2, dtype=bool)
        self._apply_variant_params(self.variant)

    def _index_cloth(self) -> None:
        m = self.model
        nx, ny = GRID
        first = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "cloth_0")
        self._vert_bodies = first + np.arange(nx * ny)
        self._vert_qadr = np.array([m.jnt_qposadr[m.body_jntadr[b]] for b in self._vert_bodies])
        self._vert_dadr = np.array([m.jnt_dofadr[m.body_jntadr[b]] for b in self._vert_bodies])
        self._corners = np.array(_corner_vertices())
        self._eq = np.array(
            [[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_EQUALITY, f"grasp_{arm}_{c}") for c in range(N_CORNERS)] for arm in ARMS]
        )
        self._grip_body = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"{arm}_gripper_base") for arm in ARMS])
        self._tool = np.array(self.index.tool_sites)
        self._flex = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_FLEX, "cloth")
        flex_eq = np.flatnonzero((m.eq_type == mujoco.mjtEq.mjEQ_FLEX) & (m.eq_obj1id == self._flex))
        if flex_eq.size != 1:
            raise RuntimeError(f"expected one edge equality for the cloth flex, found {flex_eq.size}")
        self._flex_eq = int(flex_eq[0])
        self._rest = m.body_pos[self._vert_bodies].copy()  # vertex rest positions (parent at the world origin)
        self._grip_qadr = self.index.qpos[[5, 11]]
        self._grip_lo, self._grip_hi = self.index.lower[[5, 11]], self.index.upper[[5, 11]]
        self._indexed_model = m

    def _apply_variant_params(self, variant: Variant) -> None:
        if not hasattr(self, "held"):  # during TaskSim.__init__; __init__ applies it once ready
            return
        if getattr(self, "_indexed_model", None) is not self.model:  # a recompile (set_variant) made a new model
            self._index_cloth()
        self.model.flex_edgedamping[self._flex] = variant.params["edge_damping"]
        self.model.eq_solref[self._flex_eq, 0] = variant.params["stretch"]  # >= 2 timesteps, else MuJoCo clamps it
        self.model.flex_friction[self._flex, 0] = variant.params["friction"]

    # ------------------------------------------------------------------ episode
    def _reset_task(self, rng: np.random.Generator) -> None:
        self.data.qpos[self.index.qpos] = HOME_JOINTS
        dx, dy = rng.uniform(-POSE_JITTER_M, POSE_JITTER_M, size=2)
        yaw = rng.uniform(-POSE_JITTER_YAW, POSE_JITTER_YAW)
        c, s = np.cos(yaw), np.sin(yaw)
        centre = np.array([CLOTH_CENTER[0], CLOTH_CENTER[1], 0.0])
        rel = self._rest - centre
        placed = (
            centre
            + np.array([dx, dy, 0.0])
            + np.stack([c * rel[:, 0] - s * rel[:, 1], s * rel[:, 0] + c * rel[:, 1], rel[:, 2]], -1)
        )
        for q, target, rest in zip(self._vert_qadr, placed, self._rest):
            self.data.qpos[q : q + 3] = target - rest
        self.held[:] = -1
        self.armed[:] = True
        self.model.eq_data[self._eq.ravel(), :6] = 0.0
        self.data.eq_active[self._eq.ravel()] = 0

    # ------------------------------------------------------------------ geometry
    def vertex_positions(self) -> np.ndarray:
        """World positions of all cloth vertices ``[nx*ny, 3]``, exact from ``qpos``."""
        idx = self._vert_qadr[:, None] + np.arange(3)
        return self._rest + self.data.qpos[idx]

    def corner_positions(self) -> np.ndarray:
        """``[4, 3]``: near-left, near-right, far-left, far-right."""
        return self.vertex_positions()[self._corners]

    def gripper_opening(self) -> np.ndarray:
        """Normalised measured openings of both grippers, 0 closed, 1 open."""
        return (self.data.qpos[self._grip_qadr] - self._grip_lo) / (self._grip_hi - self._grip_lo)

    @property
    def cloth_size(self) -> np.ndarray:
        return np.array([self.variant.params["width"], self.variant.params["length"]])

    def task_state(self) -> np.ndarray:
        verts = self.vertex_positions()
        return np.concatenate([verts[self._corners].ravel(), verts.mean(0), self.held + 1.0, self.cloth_size])

    def _on_table(self, verts: np.ndarray) -> bool:
        inside = (np.abs(verts[:, 0]) < TABLE_HALF[0]) & (np.abs(verts[:, 1]) < TABLE_HALF[1])
        return bool(inside.all() and verts[:, 2].min() > BELOW_TABLE_M and verts[:, 2].min() < LIFTED_OFF_M)

    def is_success(self) -> bool:
        if (self.held >= 0).any():
            return False
        verts = self.vertex_positions()
        corners = verts[self._corners]
        near, far = corners[:2], corners[2:]
        ok = np.linalg.norm(near - far, axis=-1) < SUCCESS_TOL_M
        return bool(ok.all() and (near[:, 2] < REST_HEIGHT_M).all() and self._on_table(verts))

    def is_failure(self) -> bool:
        return not self._on_table(self.vertex_positions())

    def shaped_term(self) -> float:
        c = self.corner_positions()
        return -0.01 * float(np.linalg.norm(c[:2] - c[2:], axis=-1).mean())

    # ------------------------------------------------------------------ grasp
    def _after_physics(self) -> None:
        m, d = self.model, self.data
        mujoco.mj_kinematics(m, d)  # tool and gripper frames at the current qpos (mj_step leaves them one substep behind)
        g = self.gripper_opening()
        verts = None
        for arm in range(2):
            if g[arm] > OPEN_THRESHOLD:
                if self.held[arm] >= 0:
                    d.eq_active[self._eq[arm, self.held[arm]]] = 0
                    self.held[arm] = -1
                self.armed[arm] = True
            elif g[arm] < CLOSE_THRESHOLD and self.armed[arm] and self.held[arm] < 0:
                self.armed[arm] = False
                verts = self.vertex_positions() if verts is None else verts
                corner = self._capture(arm, verts)
                if corner >= 0:
                    self._attach(arm, corner, verts[self._corners[corner]])

    def _capture(self, arm: int, verts: np.ndarray) -> int:
        """The nearest corner within the capture zone of ``arm``'s tool, not held by the other arm; -1 if none."""
        tool = self.data.site_xpos[self._tool[arm]]
        corners = verts[self._corners]
        dxy = np.linalg.norm(corners[:, :2] - tool[:2], axis=-1)
        dz = tool[2] - corners[:, 2]
        ok = (dxy < CAPTURE_RADIUS_XY) & (dz < CAPTURE_HEIGHT) & (dz > -0.005)
        other = self.held[1 - arm]
        if other >= 0:
            ok[other] = False
        if not ok.any():
            return -1
        return int(np.argmin(np.where(ok, dxy, np.inf)))

    def _attach(self, arm: int, corner: int, vertex_pos: np.ndarray) -> None:
        d, m = self.data, self.model
        e = self._eq[arm, corner]
        b = self._grip_body[arm]
        rot = d.xmat[b].reshape(3, 3)
        m.eq_data[e, 0:3] = 0.0  # the vertex body's origin is the vertex
        m.eq_data[e, 3:6] = rot.T @ (vertex_pos - d.xpos[b])  # where it is now, in the gripper's frame
        d.eq_active[e] = 1
        self.held[arm] = corner

    # ------------------------------------------------------------------ state
    def task_extra_state(self) -> np.ndarray:
        eqs = self._eq.ravel()
        return np.concatenate(
            [
                self.held.astype(np.float64),
                self.armed.astype(np.float64),
                self.model.eq_data[eqs, :6].ravel(),
                self.data.eq_active[eqs].astype(np.float64),
            ]
        )

    def set_task_extra_state(self, extra: np.ndarray) -> None:
        eqs = self._eq.ravel()
        n = eqs.size
        if extra.size != 4 + 7 * n:
            raise ValueError(f"fold_towel extra state has {extra.size} values, expected {4 + 7 * n}")
        self.held[:] = extra[0:2].astype(np.int64)
        self.armed[:] = extra[2:4] > 0.5
        self.model.eq_data[eqs, :6] = extra[4 : 4 + 6 * n].reshape(n, 6)
        self.data.eq_active[eqs] = extra[4 + 6 * n :] > 0.5


def _corner_vertices() -> tuple[int, int, int, int]:
    """Vertex indices of near-left, near-right, far-left, far-right (second grid axis fastest)."""
    nx, ny = GRID
    return (0, (nx - 1) * ny, ny - 1, nx * ny - 1)
