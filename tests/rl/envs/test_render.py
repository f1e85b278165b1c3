"""rl.envs.render: real offscreen MuJoCo frames (EGL through Mesa here), traces where their poses
project, replays that render the frames of the live run. (Without OpenGL: tests/rerank/test_render_cli.py.)"""

import dataclasses

import mujoco
import numpy as np
import pytest
import torch
from torchrl.envs import Compose, Transform, TransformedEnv

from rl import keys
from rl.data.rollout import RolloutRunner, episode_spec
from rl.envs.env import PoseToJoint, TaskEnv
from rl.envs.lift_cube import LiftCubeSim
from rl.envs.render import TASK_VIEW, EpisodeReplay, SceneRenderer, ViewCrop, chunk_traces, chunk_world_positions, score_colors
from rl.policies.scripted import make_scripted
from rl.robot.model import CAMERA_NAME
from rl.robot.pose import camera_frame


def _sim(seed: int) -> LiftCubeSim:
    sim = LiftCubeSim()
    sim.reset(sim.variants("seen")[0], seed)
    return sim


def test_two_states_render_different_frames_that_are_not_blank():
    a, b = _sim(1), _sim(2)
    with SceneRenderer(a.model, 64, 64) as ra, SceneRenderer(b.model, 64, 64) as rb:
        for cam in ("top", "overview"):
            fa, fb = ra.render(a.data, cam), rb.render(b.data, cam)
            assert fa.shape == (64, 64, 3) and fa.dtype == np.uint8
            for f in (fa, fb):
                assert f.std() > 10, f"{cam}: a blank frame"
                assert len(np.unique(f.reshape(-1, 3), axis=0)) > 50, f"{cam}: a frame of a few flat colours"
            changed = int((np.abs(fa.astype(int) - fb.astype(int)).sum(-1) > 30).sum())
            assert changed >= 4, f"{cam}: two cube poses, {changed} pixels differ"
            assert np.array_equal(fa, ra.render(a.data, cam)), "the same state renders the same frame"
        for _ in range(10):  # the arm moves: its frames change
            a.step(a.joints() + np.r_[0.08, 0.08, 0, 0, 0, 0, np.zeros(6)])
        assert not np.array_equal(ra.render(a.data, "overview"), fa)


def _project(model, data, world: np.ndarray, width: int, height: int) -> tuple[float, float]:
    """Pinhole projection of a world point into the fixed task camera (MuJoCo cameras look along
    their -z with y up; fovy is vertical); returns (column, row) with row 0 at the top."""
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA_NAME)
    rot = data.cam_xmat[cam].reshape(3, 3)  # columns: camera axes in the world
    local = rot.T @ (world - data.cam_xpos[cam])
    f = (height / 2) / np.tan(np.radians(model.cam_fovy[cam]) / 2)
    return width / 2 + f * local[0] / -local[2], height / 2 - f * local[1] / -local[2]


def test_a_candidate_trace_lands_where_its_pose_projects_in_the_camera():
    sim = _sim(0)
    r_wc, o_wc = camera_frame(sim.model, CAMERA_NAME)
    # a chunk whose left tool sweeps over the open table right of centre, 6 cm up; the right tool holds still
    world = np.stack([np.linspace(0.02, 0.20, 6), np.full(6, 0.22), np.full(6, 0.06)], axis=1)
    chunk = np.zeros((1, 6, keys.POSE_DIM))
    chunk[0, :, 0:3] = (world - o_wc) @ r_wc  # world -> policy camera frame
    chunk[0, :, 8:11] = (np.array([0.3, -0.2, 0.1]) - o_wc) @ r_wc
    assert np.allclose(chunk_world_positions(sim.model, chunk)[0, :, 0], world)
    w = h = 96
    with SceneRenderer(sim.model, w, h, cameras=("top",)) as r:
        plain = r.render(sim.data, "top").astype(int)
        for chosen in (0, None):  # the chosen candidate (a capsule), an other one (a line)
            traces = chunk_traces(sim.model, chunk, scores=None, chosen=chosen, chosen_radius=0.006, line_px=3.0)
            assert len(traces) == 1, "the still right arm draws no path"
            blue = [dataclasses.replace(t, rgba=(0.0, 0.1, 1.0, 1.0)) for t in traces]
            _check_trace_pixels(sim, plain, r.render(sim.data, "top", blue).astype(int), world, w, h)


def _check_trace_pixels(sim, plain, drawn, world, w, h):
    for k in range(5):
        mid = (world[k] + world[k + 1]) / 2
        u, v = _project(sim.model, sim.data, mid, w, h)
        px = drawn[int(v), int(u)]
        assert px[2] > px[0] + 60 and px[2] > px[1] + 40, f"segment {k} at pixel ({u:.1f}, {v:.1f}): {px}, not the trace's blue"
        assert plain[int(v), int(u), 2] < plain[int(v), int(u), 0], "the table there is not blue"
    changed = np.abs(drawn - plain).sum(-1) > 30
    cols, rows = np.nonzero(changed.T)
    u0, v0 = _project(sim.model, sim.data, world[0], w, h)
    u1, v1 = _project(sim.model, sim.data, world[-1], w, h)
    assert abs(rows.mean() - (v0 + v1) / 2) < 2 and cols.min() >= min(u0, u1) - 2 and cols.max() <= max(u0, u1) + 2, (
        "pixels changed away from the projected path"
    )


def test_candidate_traces_are_coloured_by_score_and_the_chosen_one_is_drawn_thicker_last():
    sim = _sim(0)
    chunks = np.zeros((3, 4, keys.POSE_DIM))
    chunks[:, :, 0] = np.linspace(0, 0.05, 4)[None] + np.array([0.0, 0.01, 0.02])[:, None]
    chunks[:, :, 2] = 0.9
    chunks[2, :, 8] = np.linspace(0, 0.1, 4)  # candidate 2 also moves the right tool
    traces = chunk_traces(sim.model, chunks, scores=np.array([5.0, -1.0, 2.0]), chosen=1, line_px=3.0, chosen_radius=0.004)
    colors = score_colors(np.array([0.0, 1.0]))
    assert [(t.line_px, t.radius if t.line_px is None else None) for t in traces] == [(3.0, None)] * 3 + [(None, 0.004)], (
        "candidate 0, candidate 2 (both tools) as lines, then the chosen as a capsule"
    )
    assert np.allclose(traces[0].rgba, colors[1]) and np.allclose(traces[-1].rgba, colors[0]), "highest green, lowest red"
    assert np.allclose(score_colors(np.array([3.0, 3.0]))[0], score_colors(np.array([0.0, 0.5, 1.0]))[1]), (
        "ties: the middle colour"
    )


class _LiveFrames(Transform):
    """Renders the live simulator after every reset and step of the env it is part of."""

    def __init__(self, sim, renderer):
        super().__init__(in_keys=[], out_keys=[])
        self.sim, self.renderer, self.frames = sim, renderer, []

    def _step(self, tensordict, next_tensordict):
        self.frames.append(self.renderer.render(self.sim.data, "top"))
        return next_tensordict

    def _reset(self, tensordict, tensordict_reset):
        self.frames.append(self.renderer.render(self.sim.data, "top"))
        return tensordict_reset


def test_a_replayed_recorded_episode_renders_the_frames_of_its_live_run():
    torch.set_num_threads(1)
    base = TaskEnv("lift_cube", 1, variant_set="unseen")
    sim = base.sims[0]
    renderer = SceneRenderer(sim.model, 48, 48, cameras=("top",))
    live = _LiveFrames(sim, renderer)
    env = TransformedEnv(base, Compose(PoseToJoint(), live))
    spec = episode_spec("lift_cube", "unseen", 11, 0)
    got = []
    RolloutRunner(env, make_scripted("lift_cube", noise=1.0), replan_every=8, noise_seed=5).run([spec], got.append)
    rec = got[0]
    frames = live.frames[-(rec.steps.shape[0] + 1) :]  # the reset of this episode, then one per step
    assert len(frames) == rec.steps.shape[0] + 1

    replay_sim = LiftCubeSim()
    replay = EpisodeReplay(replay_sim, rec.steps[keys.ACTION], rec.variant, spec.seed)
    replay.reset()
    with SceneRenderer(replay_sim.model, 48, 48, cameras=("top",)) as r:
        replayed = list(replay.frames(r, stride=1))
        assert [t for t, _ in replayed] == list(range(rec.steps.shape[0] + 1))
        for (t, f), live_frame in zip(replayed, frames):
            assert np.array_equal(f["top"], live_frame), f"frame {t} differs from the live run's"
        assert replay.success == rec.success and replay.steps == rec.steps.shape[0]
        assert len({f["top"].tobytes() for _, f in replayed}) > 10, "the episode moves"
        assert (
            [t for t, _ in replay.frames(r, stride=7)]
            == replay.frame_steps(7)
            == sorted(set(range(0, rec.steps.shape[0] + 1, 7)) | {rec.steps.shape[0]})
        )
    with pytest.raises(ValueError, match="joint commands"):
        EpisodeReplay(LiftCubeSim(), rec.steps[keys.ACTION][:, :6], rec.variant, spec.seed)


def _unproject(model, data, u: float, v: float, depth: float, width: int, height: int) -> np.ndarray:
    """The world point at ``depth`` in front of the task camera that lands on pixel (u, v) (``_project``'s inverse)."""
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA_NAME)
    f = (height / 2) / np.tan(np.radians(model.cam_fovy[cam]) / 2)
    local = np.array([(u - width / 2) / f * depth, -(v - height / 2) / f * depth, -depth])
    return data.cam_xpos[cam] + data.cam_xmat[cam].reshape(3, 3) @ local


def test_a_view_crop_is_a_window_of_the_same_camera_image():
    """A cropped task view is the task camera's own picture, cut out: the window of a frame twice as
    large (same viewpoint and projection), pixel for pixel, off the image's centre too."""
    sim = _sim(0)
    big, small = 256, 128
    with SceneRenderer(sim.model, big, big, cameras=("top",)) as r:
        whole = r.render(sim.data, "top").astype(int)
    # the window: columns 40..168, rows 112..240 of the large frame (a zoom of 2 on a 128-pixel frame)
    col0, row0, depth = 40, 112, 1.0
    centre = _unproject(sim.model, sim.data, col0 + small / 2, row0 + small / 2, depth, big, big)
    edge = _unproject(sim.model, sim.data, col0, row0 + small / 2, depth, big, big)
    crop = ViewCrop(centre=tuple(centre), width=2 * float(np.linalg.norm(centre - edge)))
    with SceneRenderer(sim.model, small, small, crops={"top": crop}) as r, SceneRenderer(sim.model, small, small) as plain:
        zoomed = r.render(sim.data, "top").astype(int)
        assert np.array_equal(r.render(sim.data, "overview"), plain.render(sim.data, "overview")), (
            "a crop of one camera leaves the others alone"
        )
    window = whole[row0 : row0 + small, col0 : col0 + small]
    assert zoomed.shape == window.shape
    assert np.abs(zoomed - window).mean() < 1.0, "the crop is not that window of the camera's picture"
    assert np.abs(zoomed - whole[::2, ::2]).mean() > 5, "the crop shows the whole view"


def test_the_videos_task_view_holds_the_workspace_and_bad_crops_are_refused():
    # the cube region and both arms' bases lie inside the window at table height
    for world in ([-0.21, -0.22, 0.0], [-0.11, -0.14, 0.0], [-0.16, -0.32, 0.0], [0.16, -0.32, 0.0]):
        rel = np.asarray(world) - np.asarray(TASK_VIEW.centre)
        assert np.all(np.abs(rel[:2]) < TASK_VIEW.width / 2), world
    sim = _sim(0)
    with SceneRenderer(sim.model, 96, 96, cameras=("top",), crops={"top": TASK_VIEW}) as r:
        assert r.render(sim.data, "top").std() > 10
    with pytest.raises(ValueError, match="positive width"):
        ViewCrop(centre=(0.0, 0.0, 0.0), width=0.0)
    with pytest.raises(ValueError, match="keyed by camera"):
        SceneRenderer(sim.model, 96, 96, crops={"side": TASK_VIEW})
    behind = ViewCrop(centre=(0.0, 0.05, 2.0), width=0.5)  # above the camera, which looks down
    with (
        SceneRenderer(sim.model, 32, 32, cameras=("top",), crops={"top": behind}) as r,
        pytest.raises(ValueError, match="in front"),
    ):
        r.render(sim.data, "top")
