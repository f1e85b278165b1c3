"""rerank.videos: recorded episodes replayed into labelled side-by-side MP4s (decoded back here),
GIFs and frame strips, every view labelled with its camera; rerank-eval's videos leave their footer
to the page; one file name for an episode's files; replays that do not retrace their recording are refused."""

from pathlib import Path

import imageio.v2 as iio
import numpy as np
import pytest
import torch
from PIL import Image

from rl.data.rollout import RolloutRunner, episode_spec
from rl.envs.env import make_env
from rl.policies.scripted import make_scripted
from rerank.policy import RerankedPolicy
from rerank.random_critic import RandomCritic
from rerank.video_labels import label_view
from rerank.videos import (
    VideoSettings,
    compose_frame,
    evaluation_videos,
    load_recording,
    paired_video,
    recording_from_episode,
    recording_path,
    render_recording,
    save_recording,
    video_name,
    write_mp4,
)


def test_a_written_mp4_decodes_to_its_frames_and_size(tmp_path):
    rng = np.random.default_rng(0)
    frames = [np.full((48, 80, 3), 20 * i, np.uint8) + rng.integers(0, 8, (48, 80, 3), dtype=np.uint8) for i in range(7)]
    path = write_mp4(frames, tmp_path / "a.mp4", fps=10)
    with iio.get_reader(path) as reader:
        decoded = [f for f in reader]
        assert reader.get_meta_data()["fps"] == 10
    assert len(decoded) == 7 and decoded[0].shape == (48, 80, 3)
    errors = [np.abs(d.astype(int) - f.astype(int)).mean() for d, f in zip(decoded, frames)]
    assert max(errors) < 6, errors  # lossy, but the same pictures in the same order


@pytest.fixture(scope="module")
def paired_recordings():
    """One unseen lift start run by the base and by reranked-of-4 (uniform scores) recording its candidates."""
    torch.set_num_threads(1)
    spec = episode_spec("lift_cube", "unseen", 3, 0)
    recs = []
    for key, label, policy in [
        ("base#0", "base", make_scripted("lift_cube", noise=1.0)),
        (
            "reranked@4",
            "reranked-of-4",
            RerankedPolicy(make_scripted("lift_cube", noise=1.0), RandomCritic(0), n=4, record_candidates=True),
        ),
    ]:
        got = []
        RolloutRunner(make_env("lift_cube", 1, variant_set="unseen"), policy, replan_every=8, noise_seed=1).run(
            [spec], got.append
        )
        recs.append(recording_from_episode(got[0], "lift_cube", key, label, spec.seed))
    return recs


def test_recordings_hold_what_a_replay_and_its_traces_need(paired_recordings, tmp_path):
    base, reranked = paired_recordings
    assert base["start_digest"] == reranked["start_digest"], "the arms start from one state"
    assert base["candidates"] is None and base["scores"] is None
    nd = reranked["decision_t"].shape[0]
    assert reranked["candidates"].shape == (nd, 4, 16, 16) and reranked["scores"].shape == (nd, 4)
    chosen = reranked["candidates"][torch.arange(nd), reranked["chosen"]]
    assert torch.equal(chosen, reranked["chunks"]), "the chunk executed is the candidate the selector chose"
    path = recording_path(tmp_path, "reranked@4", 0)
    assert path.name == "e00000_reranked_4.pt"
    save_recording(path, reranked)
    again = load_recording(path)
    assert torch.equal(again["actions"], reranked["actions"]) and again["success"] == reranked["success"]


def test_a_paired_video_is_labelled_side_by_side_with_the_candidates_drawn(paired_recordings, tmp_path):
    s = VideoSettings(width=64, height=64, stride=8, cameras=("top", "overview"), gif_scale=0.5)
    info = paired_video(paired_recordings, s, tmp_path, video_name(0))
    assert info["mp4"] == "episode_00000.mp4" and info["footer"].startswith("same start in every arm: state ") and info["scores"]
    longest = max(int(r["steps"]) for r in paired_recordings)
    expected = len(set(range(0, longest + 1, 8)) | {longest})
    with iio.get_reader(tmp_path / info["mp4"]) as reader:
        frames = [f for f in reader]
    assert info["frames"] == expected == len(frames)
    h, w = frames[0].shape[:2]
    assert (w, h) == (info["width"], info["height"]) and w == 128 and h % 16 == 0 and h > 2 * 64 + 30
    last = frames[-1].astype(int)
    # the label bar above each column carries text: light pixels on the dark bar
    for col in (slice(0, 64), slice(64, 128)):
        bar = last[:28, col]
        assert (bar.sum(-1) > 400).sum() > 40, "no label text"
    gif = Image.open(tmp_path / info["gif"])
    assert gif.size == (64, h // 2) and gif.n_frames == len(frames[::2])
    strip = np.asarray(Image.open(tmp_path / info["strip"]))
    assert strip.shape[1] > 3 * 64 and strip.shape[0] > 2 * 64

    # the candidates are drawn: the reranked arm's frames with and without traces differ
    plain = render_recording(paired_recordings[1], VideoSettings(width=64, height=64, stride=8, traces=False))
    drawn = render_recording(paired_recordings[1], s)
    diff = [
        int((np.abs(a["overview"].astype(int) - b["overview"].astype(int)).sum(-1) > 40).sum())
        for (_, a), (_, b) in zip(plain, drawn)
    ]
    assert diff[0] > 5, diff


def test_a_replay_that_does_not_retrace_its_recording_is_refused(paired_recordings):
    s = VideoSettings(width=32, height=32, stride=50, cameras=("top",), traces=False)
    wrong_seed = {**paired_recordings[0], "seed": paired_recordings[0]["seed"] + 1}
    with pytest.raises(ValueError, match="started from state"):
        render_recording(wrong_seed, s)
    wrong_outcome = {**paired_recordings[0], "success": not paired_recordings[0]["success"]}
    with pytest.raises(ValueError, match="the recording"):
        render_recording(wrong_outcome, s)


def test_video_settings_are_checked():
    assert VideoSettings.from_config({"n": 16, "cameras": ["top"], "width": 96}).cameras == ("top",)
    with pytest.raises(ValueError, match="^stride must be >= 1, got 0$"):  # the schema's bound (VideoConfig)
        VideoSettings.from_config({"stride": 0})
    with pytest.raises(ValueError, match="out of range"):
        VideoSettings.from_config({"width": 8})
    with pytest.raises(ValueError, match=r"^VideoConfig: unknown key 'fsp': did you mean 'fps'\?$"):
        VideoSettings.from_config({"fsp": 10})


def test_video_settings_from_the_typed_config():
    from rerank.config import Camera, VideoConfig

    s = VideoSettings.from_config(VideoConfig(n=4, width=64, height=48, cameras=[Camera.overview], fps=10.0, gif=False))
    assert (s.width, s.height, s.cameras, s.fps, s.gif) == (64, 48, ("overview",), 10.0, False)
    assert type(s.cameras[0]) is str  # not the enum: what the renderer and the labels look up
    assert VideoSettings.from_config(None) == VideoSettings.from_config(VideoConfig()) == VideoSettings()


def test_the_footer_fits_any_width():
    from rerank.video_labels import legend

    for width in (40, 66, 128, 300, 1200):  # a strip of one cell is as narrow as one frame
        panel = legend(width, 9, "same start in every arm: state 0123abcd (digests match)")
        assert panel.shape[1] == width and panel.shape[2] == 3


def test_one_name_for_an_episodes_files():
    assert video_name(0) == "episode_00000" and video_name(123) == "episode_00123"
    assert recording_path(Path("r"), "base#0", 123).name.startswith("e00123_"), "as many digits as the recordings"
    with pytest.raises(ValueError, match="not negative"):
        video_name(-1)


def test_each_view_is_labelled_with_its_camera_name():
    s = VideoSettings(width=128, height=96, cameras=("top", "overview"))
    assert s.camera_label("top") == "top: task camera (zoomed)" and s.camera_label("overview") == "overview camera"
    assert VideoSettings(task_view=None).camera_label("top") == "top: task camera"
    grey = {c: np.full((96, 128, 3), 128, np.uint8) for c in s.cameras}
    rec = {"label": "base", "episode": 0, "success": True, "steps": 10, "candidates": None}
    frame = compose_frame([rec], [grey], [0], s, footer=None)
    end = max(i for i in range(frame.shape[0]) if (frame[i] == 128).any()) + 1  # below: black padding to 16 rows
    head = end - 2 * 96  # the label bar above the views
    for k, cam in enumerate(s.cameras):
        view = frame[head + 96 * k : head + 96 * (k + 1)].astype(int)
        corner, rest = view[:14, :90], view[30:, :]
        assert (corner.sum(-1) > 450).sum() > 15, f"{cam}: no light text in the corner"  # brighter than the grey picture
        assert (corner.sum(-1) < 300).sum() > 100, f"{cam}: no dark box behind the text"
        assert (rest == 128).all(), f"{cam}: the label spills over the picture"
    alone = label_view(grey["top"], "top: task camera", 12)
    assert alone.shape == grey["top"].shape and (grey["top"] == 128).all(), "the frame itself is not changed"


def test_evaluation_videos_are_named_as_rerank_render_and_leave_the_footer_to_the_page(paired_recordings, tmp_path):
    for rec in paired_recordings:
        save_recording(recording_path(tmp_path / "videos" / "recordings", rec["key"], 0), rec)
    s = VideoSettings(width=64, height=64, stride=40, cameras=("top", "overview"), gif=False)
    (item,) = evaluation_videos(tmp_path, [r["key"] for r in paired_recordings], 1, s)
    assert item["mp4"] == f"videos/{video_name(0)}.mp4" and (tmp_path / item["mp4"]).exists()
    assert item["poster"] == f"videos/{video_name(0)}_poster.png" and item["strip"] == f"videos/{video_name(0)}_strip.png"
    assert item["footer"] == f"same start in every arm: state {item['start_digest'][:8]} (digests match)" and item["scores"]
    with_footer = paired_video(paired_recordings, s, tmp_path / "own", "x")
    assert item["width"] == with_footer["width"] and item["height"] < with_footer["height"], "the frames leave the footer out"
    assert Image.open(tmp_path / item["strip"]).size[1] > 2 * 64, "the strip keeps its footer"
