"""Offscreen rendering of a task's simulator state, with action chunks drawn into the scene.

:class:`SceneRenderer` owns one ``mujoco.Renderer`` (one OpenGL context and one offscreen
buffer) for a task model and renders the current state of a :class:`~rl.envs.sim.TaskSim` (or any
``MjData`` of that model) from

- ``"top"``, the fixed task camera that defines the policy frame of the pose contract
  (:data:`rl.robot.model.CAMERA_NAME`), and
- ``"overview"``, a free camera in front of and above the arms (:data:`OVERVIEW`),

at any size (the offscreen buffer is raised on the renderer's own copy of the model when a
larger frame is asked for). A camera can be given a :class:`ViewCrop`: the frame is then a window
of that camera's image (the same viewpoint and projection, the frustum narrowed), so a video can
show the task camera's workspace closer without another camera (:data:`TASK_VIEW`). Paths such as
a chunk's end-effector positions are added to the
scene as lines or capsules (:class:`Trace`), so the camera projects and occludes them like the
robot itself: a trace point lands on the pixel its world position projects to. Candidates are
lines a few pixels wide and the chosen one a capsule: a capsule is a lit solid of hundreds of
triangles, and 16 candidates of them cost ten times a frame in a software renderer.

Shadows are off by default: with Mesa's software rasteriser they cost about nine tenths of a
frame (``shadows=True`` turns them on). The OpenGL backend is MuJoCo's, chosen by ``MUJOCO_GL``
when ``mujoco`` is first imported (``egl`` by default on a Linux machine without a display, see
:mod:`rl`; ``osmesa`` also works without a GPU). When none loads, :func:`open_renderer` raises
:class:`RendererUnavailable` naming the Debian packages that provide one (:data:`GL_PACKAGES`).
"""

from __future__ import annotations

import copy
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import mujoco
import numpy as np
import torch

from rl import keys
from rl.errors import SetupError
from rl.robot.model import CAMERA_NAME
from rl.robot.pose import camera_frame, camera_to_world_position

GL_PACKAGES = (
    "EGL through Mesa: apt-get install -y libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri "
    "(then MUJOCO_GL=egl, the default without a display), or OSMesa: apt-get install -y libosmesa6 "
    "(then MUJOCO_GL=osmesa)"
)
CAMERAS = ("top", "overview")
#: the free overview camera: in front of the arms (they face +y), a little to the left arm's side,
#: looking down at the workspace in front of both bases
OVERVIEW = {"lookat": (-0.05, -0.21, 0.03), "distance": 0.68, "azimuth": -100.0, "elevation": -40.0}
_MAX_GEOM = 10_000


@dataclass(frozen=True)
class ViewCrop:
    """A window of a camera's image: centred on the world point ``centre`` and ``width`` metres
    across at that point's depth (its height follows the frame's aspect ratio)."""

    centre: tuple[float, float, float]
    width: float

    def __post_init__(self) -> None:
        if len(self.centre) != 3 or not self.width > 0:
            raise ValueError(f"a view crop needs a 3D centre and a positive width, got {self}")


#: what the videos show of the task camera: the table from its near edge (the arms' bases) to just
#: beyond their reach, the cube region and the cloth in it, 0.56 m across at table height; the full
#: view is 1.15 m across, mostly bare table and the void beyond the table's edges
TASK_VIEW = ViewCrop(centre=(0.0, -0.16, 0.0), width=0.56)


class RendererUnavailable(SetupError):
    """No OpenGL backend could be loaded for MuJoCo's offscreen renderer."""


def gl_backend() -> str:
    """The backend MuJoCo loaded (``MUJOCO_GL`` as it was when ``mujoco`` was imported; ``glfw`` if unset)."""
    try:
        from mujoco.rendering.classic import gl_context

        return getattr(gl_context, "_MUJOCO_GL", "") or "glfw"
    except ImportError:
        return os.environ.get("MUJOCO_GL", "") or "glfw"


def open_renderer(model: mujoco.MjModel, width: int, height: int, max_geom: int = _MAX_GEOM) -> mujoco.Renderer:
    """A ``mujoco.Renderer`` of ``width`` x ``height`` for ``model``; :class:`RendererUnavailable`
    (one line, naming the Debian packages) when no OpenGL backend loads."""
    if width < 1 or height < 1:
        raise ValueError(f"frame size must be positive, got {width}x{height}")
    glob = model.vis.global_
    if width > glob.offwidth or height > glob.offheight:  # a larger offscreen buffer, on a copy of the model
        model = copy.copy(model)
        model.vis.global_.offwidth = max(width, glob.offwidth)
        model.vis.global_.offheight = max(height, glob.offheight)
    try:
        return mujoco.Renderer(model, height=height, width=width, max_geom=max_geom)
    except Exception as e:  # ImportError, mujoco.FatalError, OpenGL's NullFunctionError, ...: no GL backend
        _let_failed_renderer_close(e)
        reason = " ".join(str(e).split())[:160]
        backend = gl_backend()
        hint = ""
        if backend == "glfw" and not os.environ.get("DISPLAY"):
            hint = (
                "; GLFW needs a display: set MUJOCO_GL=egl (or osmesa) before mujoco is first imported "
                "(importing rl first does that)"
            )
        raise RendererUnavailable(
            f"no OpenGL backend loads for MuJoCo rendering (MUJOCO_GL={backend!r}: "
            f"{type(e).__name__}: {reason}){hint}; install {GL_PACKAGES}"
        ) from e


def _let_failed_renderer_close(e: BaseException) -> None:
    """MuJoCo 3's ``Renderer`` whose ``__init__`` failed cannot be closed (its ``__del__`` reads a
    context it never set, and prints a traceback at exit): give it one, so it closes quietly."""
    tb = e.__traceback__
    while tb is not None:
        obj = tb.tb_frame.f_locals.get("self")
        if isinstance(obj, mujoco.Renderer) and not hasattr(obj, "_mjr_context"):
            obj._mjr_context = None
        tb = tb.tb_next


def check_renderer() -> str:
    """Raise :class:`RendererUnavailable` now, before any work, when no GL backend loads; else the backend's name."""
    model = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom size="0.1"/></worldbody></mujoco>')
    open_renderer(model, 16, 16).close()
    return gl_backend()


@dataclass(frozen=True)
class Trace:
    """A path of world points ``[P, 3]`` in ``rgba``: connected capsules of ``radius`` metres, or
    with ``line_px`` lines that many pixels wide (about 7x cheaper in a software renderer: a
    capsule is hundreds of triangles, benchmarks/render_speed.py)."""

    points: np.ndarray
    rgba: tuple[float, float, float, float]
    radius: float = 0.002
    line_px: float | None = None


def overview_camera() -> mujoco.MjvCamera:
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = OVERVIEW["lookat"]
    cam.distance, cam.azimuth, cam.elevation = OVERVIEW["distance"], OVERVIEW["azimuth"], OVERVIEW["elevation"]
    return cam


def _is_robot_model(model: mujoco.MjModel) -> bool:
    """Whether ``model`` is one of this package's robot scenes (it has the pose contract's camera)."""
    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA_NAME) >= 0


#: Meta-World's overview: a free camera facing the robot across the table (its own "corner"
#: cameras render upside down, so they are not used)
METAWORLD_OVERVIEW = {"lookat": (0.0, 0.65, 0.15), "distance": 1.1, "azimuth": 180.0, "elevation": -25.0}


def _free_camera(lookat, distance: float, azimuth: float, elevation: float) -> mujoco.MjvCamera:
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = lookat
    cam.distance, cam.azimuth, cam.elevation = float(distance), float(azimuth), float(elevation)
    return cam


def _model_cameras(model: mujoco.MjModel) -> dict:
    """``"top"`` and ``"overview"`` of another model (a gymnasium MuJoCo env, Meta-World): Meta-World's
    ``topview`` camera and :data:`METAWORLD_OVERVIEW`; for other models free cameras on the model's
    centre, from above and from the front-side."""
    names = {model.camera(i).name for i in range(model.ncam)}
    if "topview" in names:  # Meta-World
        return {"top": "topview", "overview": _free_camera(**METAWORLD_OVERVIEW)}
    centre, extent = model.stat.center.copy(), float(model.stat.extent)
    return {"top": _free_camera(centre, 2.0 * extent, 90.0, -89.0), "overview": _free_camera(centre, 2.0 * extent, 135.0, -30.0)}


class SceneRenderer:
    """Frames of one task model's states from ``cameras`` (``"top"``, ``"overview"``), ``width`` x ``height``."""

    def __init__(
        self,
        model: mujoco.MjModel,
        width: int = 128,
        height: int = 128,
        cameras: Sequence[str] = CAMERAS,
        shadows: bool = False,
        crops: Mapping[str, ViewCrop] | None = None,
    ):
        unknown = [c for c in cameras if c not in CAMERAS]
        if unknown or not cameras:
            raise ValueError(f"cameras must be some of {list(CAMERAS)}, got {list(cameras)}")
        self.crops = dict(crops or {})
        if set(self.crops) - set(CAMERAS):
            raise ValueError(f"crops are keyed by camera, some of {list(CAMERAS)}, got {sorted(self.crops)}")
        self.model, self.width, self.height, self.cameras = model, int(width), int(height), tuple(cameras)
        self._renderer = open_renderer(model, self.width, self.height)
        if _is_robot_model(model):
            self._cams = {"top": CAMERA_NAME, "overview": overview_camera()}
        else:  # another model's views (rl.envs.gym_env.GymReplaySim): whole images, no task-camera window
            self._cams, self.crops = _model_cameras(model), {}
        self.shadows = bool(shadows)  # shadow maps cost ~90% of a software-rendered frame (benchmarks/render_speed.py)

    def render(self, data: mujoco.MjData, camera: str = "top", traces: Sequence[Trace] = ()) -> np.ndarray:
        """The frame ``[H, W, 3]`` uint8 of ``data``'s current state from ``camera``, ``traces`` drawn in."""
        if camera not in self._cams:
            raise ValueError(f"camera must be one of {list(CAMERAS)}, got {camera!r}")
        r = self._renderer
        r.update_scene(data, camera=self._cams[camera])
        if camera in self.crops:
            crop_scene_camera(r.scene, self.crops[camera], self.width / self.height)
        r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = self.shadows
        add_traces(r.scene, traces)
        return r.render().copy()

    def render_all(self, data: mujoco.MjData, traces: Sequence[Trace] = ()) -> dict[str, np.ndarray]:
        """One frame per camera of this renderer."""
        return {c: self.render(data, c, traces) for c in self.cameras}

    def close(self) -> None:
        self._renderer.close()

    def __enter__(self) -> "SceneRenderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def crop_scene_camera(scene: mujoco.MjvScene, crop: ViewCrop, aspect: float) -> None:
    """Narrow the frustum of ``scene``'s camera (as :meth:`mujoco.Renderer.update_scene` set it) to
    ``crop``: an off-axis window of the same projection, so every point lands where it would in a
    larger frame of the whole view, cut out (``aspect`` = frame width / height)."""
    for cam in (scene.camera[0], scene.camera[1]):  # the two eyes; a mono frame renders their average
        fwd, up = np.asarray(cam.forward, float), np.asarray(cam.up, float)
        right = np.cross(fwd, up)
        d = np.asarray(crop.centre, float) - np.asarray(cam.pos, float)
        depth = float(d @ fwd)
        if depth <= cam.frustum_near:
            raise ValueError(f"the crop centre {crop.centre} is not in front of the camera")
        scale = cam.frustum_near / depth  # metres at the crop's depth -> the near plane, where the frustum lives
        half_w = 0.5 * crop.width * scale
        half_h = half_w / aspect
        centre_y = float(d @ up) * scale
        cam.frustum_center = float(d @ right) * scale
        cam.frustum_width = half_w  # a half-width despite the name (0 = from the viewport's aspect)
        cam.frustum_bottom, cam.frustum_top = centre_y - half_h, centre_y + half_h


def add_traces(scene: mujoco.MjvScene, traces: Sequence[Trace]) -> int:
    """Append every trace's segments to ``scene`` (capsules or lines); returns how many were added
    (segments beyond the scene's capacity are dropped, never written past it)."""
    added = 0
    eye, zero = np.eye(3).flatten(), np.zeros(3)
    for tr in traces:
        pts = np.asarray(tr.points, dtype=np.float64)
        rgba = np.asarray(tr.rgba, dtype=np.float32)
        kind = mujoco.mjtGeom.mjGEOM_LINE if tr.line_px else mujoco.mjtGeom.mjGEOM_CAPSULE
        width = float(tr.line_px) if tr.line_px else tr.radius
        for a, b in zip(pts[:-1], pts[1:]):
            if scene.ngeom >= scene.maxgeom:
                return added
            if not np.all(np.isfinite(a)) or not np.all(np.isfinite(b)) or np.allclose(a, b, atol=1e-9):
                continue
            g = scene.geoms[scene.ngeom]
            mujoco.mjv_initGeom(g, kind, np.array([width, 0.0, 0.0]), zero, eye, rgba)
            mujoco.mjv_connector(g, kind, width, a, b)
            g.emission = 0.6  # traces stay readable in the shadow of an arm
            scene.ngeom += 1
            added += 1
    return added


# ------------------------------------------------------------------------------------ chunk traces
def chunk_world_positions(model: mujoco.MjModel, chunks: np.ndarray | torch.Tensor) -> np.ndarray:
    """The tool positions of pose chunks ``[..., T, 16]`` (policy camera frame) in the world, ``[..., T, 2, 3]``
    (left tool, right tool)."""
    r_wc, o_wc = camera_frame(model, CAMERA_NAME)
    c = torch.as_tensor(np.asarray(chunks), dtype=torch.float64)
    if c.shape[-1] != keys.POSE_DIM:
        raise ValueError(f"chunks must be [..., T, {keys.POSE_DIM}] poses, got {tuple(c.shape)}")
    pos = torch.stack([c[..., 0:3], c[..., keys.ARM_POSE_DIM : keys.ARM_POSE_DIM + 3]], dim=-2)
    return camera_to_world_position(r_wc, o_wc, pos).numpy()


def score_colors(scores: np.ndarray, cmap: str = "RdYlGn") -> np.ndarray:
    """RGBA ``[N, 4]`` for ``scores [N]`` normalised to [0, 1] over the N (all equal: the middle colour)."""
    from matplotlib import colormaps

    s = np.asarray(scores, dtype=np.float64)
    lo, hi = np.nanmin(s), np.nanmax(s)
    u = np.full_like(s, 0.5) if not np.isfinite(hi - lo) or hi - lo < 1e-12 else (s - lo) / (hi - lo)
    return np.asarray(colormaps[cmap](np.nan_to_num(u, nan=0.0)), dtype=np.float64)


def chunk_traces(
    model: mujoco.MjModel,
    chunks: np.ndarray | torch.Tensor,
    scores: np.ndarray | None = None,
    chosen: int | None = None,
    start: np.ndarray | None = None,
    line_px: float = 2.0,
    chosen_radius: float = 0.0045,
    moving_tol: float = 0.003,
) -> list[Trace]:
    """Traces of N candidate chunks ``[N, T, 16]``: each one's left-tool path, and its right-tool
    path where that arm moves (by more than ``moving_tol`` metres), coloured by ``scores`` (red
    low, green high; white without scores), as ``line_px`` lines; the ``chosen`` one a capsule of
    ``chosen_radius`` metres, drawn last (on top). ``start`` ``[16]``: the current pose, where
    each path starts."""
    pos = chunk_world_positions(model, chunks)  # [N, T, 2, 3]
    if start is not None:
        first = chunk_world_positions(model, np.asarray(start)[None, None])[0]  # [1, 2, 3]
        pos = np.concatenate([np.broadcast_to(first, (pos.shape[0], 1, 2, 3)), pos], axis=1)
    n = pos.shape[0]
    colors = score_colors(scores) if scores is not None else np.tile([1.0, 1.0, 1.0, 1.0], (n, 1))
    order = [i for i in range(n) if i != chosen] + ([chosen] if chosen is not None else [])
    out = []
    for i in order:
        for arm in (0, 1):
            path = pos[i, :, arm]
            if arm == 1 and np.ptp(path, axis=0).max() <= moving_tol:
                continue
            if i == chosen:
                out.append(Trace(path, tuple(colors[i]), radius=chosen_radius))
            else:
                out.append(Trace(path, tuple(colors[i]), line_px=line_px))
    return out


# ------------------------------------------------------------------------------------ replay
class EpisodeReplay:
    """A recorded episode simulated again: ``sim.reset(variant, seed)`` (then ``sim.set_state(state)``
    when the episode started from a saved state), then ``sim.step`` with each recorded joint
    command. The commands are what the episode's simulator was stepped with (float32 in the data,
    widened to float64 exactly as the env does), so the replay retraces it bit for bit.

    After :meth:`frames` has run: ``start_state`` (the simulator state before the first step),
    ``success`` and ``steps`` (how many commands ran before the episode ended).
    """

    def __init__(self, sim, actions: np.ndarray | torch.Tensor, variant: int, seed: int, state: np.ndarray | None = None):
        self.sim, self.variant, self.seed = sim, int(variant), int(seed)
        self.actions = np.asarray(actions, dtype=np.float32).astype(np.float64)
        dim = int(getattr(sim, "action_dim", keys.JOINT_DIM))  # a gym env's own actions (GymReplaySim)
        if self.actions.ndim != 2 or self.actions.shape[1] != dim:
            raise ValueError(
                f"recorded actions must be [steps, {dim}] commands (the robot tasks' joint commands, a gym "
                f"env's actions), got {self.actions.shape}"
            )
        self.state = None if state is None else np.asarray(state, dtype=np.float64)
        self.start_state: np.ndarray | None = None
        self.success = False
        self.steps = 0

    def reset(self) -> None:
        sim = self.sim
        sim.reset(sim.variant_by_id(self.variant), self.seed)
        if self.state is not None:
            sim.set_state(self.state)
        self.start_state = sim.get_state()
        self.success, self.steps = False, 0

    def frame_steps(self, stride: int) -> list[int]:
        """The steps whose state :meth:`frames` renders: ``0, stride, 2 stride, ...`` and the last."""
        n = self.actions.shape[0]
        return sorted(set(range(0, n + 1, max(1, int(stride)))) | {n})

    def frames(self, renderer: SceneRenderer, stride: int = 1, traces_at=None):
        """Yield ``(t, {camera: frame})`` for the state after ``t`` commands, at :meth:`frame_steps`;
        ``traces_at(t)`` gives the traces drawn into that frame. A replay that ends earlier than the
        recording (a different simulation) raises."""
        self.reset()
        want = set(self.frame_steps(stride))
        n = self.actions.shape[0]
        for t in range(n + 1):
            if t in want:
                yield t, renderer.render_all(self.sim.data, traces_at(t) if traces_at is not None else ())
            if t == n:
                break
            _, terminated, truncated, success = self.sim.step(self.actions[t])
            self.steps, self.success = t + 1, bool(success) or self.success
            if (terminated or truncated) and t + 1 < n:
                raise ValueError(
                    f"the replay ended at step {t + 1} but the recording has {n} steps: "
                    "it did not retrace the recorded episode (wrong variant, seed or task version)"
                )
