"""Episode videos: recorded episodes replayed and rendered, labelled, written as MP4, GIF and a frame strip.

Nothing is rendered while an evaluation runs. The episodes to show are *recorded* (their joint
commands, and at each decision the chunk, and for a reranked arm all N candidates with the
critic's scores: :func:`rerank.video_recordings.recording_from_episode`), and rendered afterwards
by replaying those commands from the episode's start (:class:`rl.envs.render.EpisodeReplay`), which
retraces the episode exactly; the replay checks that it started from the recorded start state (by
digest) and reached the recorded outcome, so a video can never show another episode than the table
counts.

:func:`paired_video` puts several recordings of one start side by side (base and reranked in
``rerank-eval ... videos=K``; one recording in ``rerank-render``): one column per arm, one row
per camera, each view labelled with its camera's name, a label bar per arm (arm, episode, outcome,
step) and a footer with the shared start digest and the score colour scale. The task camera's view
is a window of its image on the workspace (:data:`rl.envs.render.TASK_VIEW`: the same viewpoint and
projection, closer). In ``rerank-eval``'s videos the footer is left out of the frames and shown by
report.html under the player instead, where the player's controls do not cover it. Every file of
one episode is named by :func:`video_name` (``episode_00003.mp4``, ...), by both commands. At
each decision of an arm that recorded candidates, the N candidates' tool paths are drawn into the
scene coloured by the critic's score (red low, green high) and the chosen one thicker; an arm
without candidates shows the chunk it executes, white.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rl import keys
from rl.data.rollout import state_digest
from rl.config import typed
from rl.envs.families import family_part
from rl.envs.registry import replay_sim
from rl.envs.render import TASK_VIEW, EpisodeReplay, SceneRenderer, ViewCrop, chunk_traces
from rl.robot.model import CAMERA_NAME
from rerank.config import VideoConfig
from rerank.video_labels import FG, font_size, label_view, legend, outcome, text_panel, view_font_size
from rerank.video_recordings import (  # re-exported: rerank.videos is the videos' public module
    RECORDING_FORMAT,  # noqa: F401
    load_recording,
    recording_from_episode,  # noqa: F401
    recording_path,
    save_recording,  # noqa: F401
)

_MACRO = 16  # H.264 frames are coded in 16x16 blocks: frames are padded to multiples of it


_DEFAULTS = VideoConfig()  # the defaults live once, in the config schema (configs/evaluate.yaml's video:)
#: what each view is labelled with in the frames; the task camera is the pose contract's frame
CAMERA_LABELS = {CAMERA_NAME: f"{CAMERA_NAME}: task camera", "overview": "overview camera"}


def video_name(episode: int) -> str:
    """The stem of one episode's files (``episode_00003`` -> ``.mp4``, ``.gif``, ``_strip.png``, ``_poster.png``):
    five digits, as the episode recordings (:func:`recording_path`), for ``rerank-eval`` and ``rerank-render`` alike."""
    if int(episode) < 0:
        raise ValueError(f"an episode id is not negative, got {episode}")
    return f"episode_{int(episode):05d}"


@dataclass(frozen=True)
class VideoSettings:
    """How episodes are rendered: frame size per camera, every ``stride``-th control step, cameras,
    playback ``fps``, a GIF at ``gif_scale`` of the MP4's size (every second video frame), shadows
    (costly in software), whether candidate traces are drawn, and the window of the task camera's
    image shown (``task_view``; ``None``: its whole image). ``task_view`` is not a config field
    (``VideoConfig``): configs get the default."""

    width: int = _DEFAULTS.width
    height: int = _DEFAULTS.height
    stride: int = _DEFAULTS.stride
    cameras: tuple[str, ...] = tuple(c.value for c in _DEFAULTS.cameras)
    fps: float = _DEFAULTS.fps
    gif: bool = _DEFAULTS.gif
    gif_scale: float = _DEFAULTS.gif_scale
    shadows: bool = _DEFAULTS.shadows
    traces: bool = _DEFAULTS.traces
    task_view: ViewCrop | None = TASK_VIEW

    def crops(self) -> dict[str, ViewCrop]:
        """The renderer's view crops: the task camera's window, where it is rendered."""
        return {CAMERA_NAME: self.task_view} if self.task_view is not None and CAMERA_NAME in self.cameras else {}

    def camera_label(self, camera: str) -> str:
        """The text drawn on ``camera``'s view."""
        label = CAMERA_LABELS.get(camera, camera)
        return label + (" (zoomed)" if camera in self.crops() else "")

    @classmethod
    def from_config(cls, cfg: VideoConfig | Mapping[str, Any] | None) -> "VideoSettings":
        """The settings of a ``video`` config (a mapping is typed, :func:`rl.config.typed`; ``None``:
        the defaults). Its ``n`` is the evaluation's choice of arm, not a rendering setting."""
        cfg = typed(VideoConfig, {} if cfg is None else cfg)
        s = cls(
            width=cfg.width,
            height=cfg.height,
            stride=cfg.stride,
            cameras=tuple(str(c) for c in cfg.cameras),
            fps=cfg.fps,
            gif=cfg.gif,
            gif_scale=cfg.gif_scale,
            shadows=cfg.shadows,
            traces=cfg.traces,
        )
        if s.width < 16 or s.height < 16 or s.stride < 1 or s.fps <= 0 or not 0 < s.gif_scale <= 1:
            raise ValueError(f"video settings out of range: {s} (width, height >= 16, stride >= 1, fps > 0, 0 < gif_scale <= 1)")
        return s


# ------------------------------------------------------------------------------------ rendering
def _traces_at(recording: dict, model):
    """``t -> traces`` of the decision in force at step ``t`` (the last one made at or before it)."""
    dec_t = recording["decision_t"].numpy()
    if len(dec_t) == 0 or recording["chunks"].shape[-1] != keys.POSE_DIM:  # a gym env's actions have no tool path
        return lambda t: []
    cands, scores, chosen = recording["candidates"], recording["scores"], recording["chosen"]
    poses = recording["decision_pose"]
    cache: dict[int, list] = {}

    def at(t: int) -> list:
        d = max(0, int(np.searchsorted(dec_t, t, side="right")) - 1)
        if d not in cache:
            start = poses[d].numpy() if poses is not None else None
            if cands is not None:
                cache[d] = chunk_traces(model, cands[d].numpy(), scores[d].numpy(), int(chosen[d]), start=start)
            else:
                cache[d] = chunk_traces(model, recording["chunks"][d : d + 1].numpy(), None, 0, start=start)
        return cache[d]

    return at


def render_recording(recording: dict, settings: VideoSettings) -> list[tuple[int, dict[str, np.ndarray]]]:
    """Replay ``recording`` and render it: ``[(t, {camera: frame})]`` at every ``stride``-th step and
    the last. Raises when the replay does not start from the recorded start state or does not
    reach the recorded outcome."""
    sim = replay_sim(recording["task"])
    state = recording.get("state")
    replay = EpisodeReplay(
        sim, recording["actions"], recording["variant"], recording["seed"], None if state is None else np.asarray(state)
    )
    replay.reset()  # selects the variant (which may compile another model) before the renderer binds to it
    where = f"{recording['task']} episode {recording['episode']} ({recording.get('label', recording.get('key', ''))})"
    first = recording.get("first_observation")
    if first is not None and not np.array_equal(sim.state().astype(np.float32), np.asarray(first, dtype=np.float32)):
        raise ValueError(
            f"replay of {where} does not start from the recorded first observation "
            "(the dataset's seed or variant does not give its start)"
        )
    with SceneRenderer(
        sim.model, settings.width, settings.height, settings.cameras, shadows=settings.shadows, crops=settings.crops()
    ) as r:
        traces = _traces_at(recording, sim.model) if settings.traces else None
        frames = list(replay.frames(r, settings.stride, traces))
    if recording.get("start_digest") and state_digest(replay.start_state) != recording["start_digest"]:
        raise ValueError(
            f"replay of {where} started from state {state_digest(replay.start_state)}, "
            f"not the recorded {recording['start_digest']}"
        )
    if replay.success != bool(recording["success"]):
        raise ValueError(
            f"replay of {where} ended {'in success' if replay.success else 'without success'}, "
            f"the recording {'succeeded' if recording['success'] else 'did not'}"
        )
    return frames


# ------------------------------------------------------------------------------------ layout (text: rerank.video_labels)
#: what a gym-family task's views are labelled with (rl.envs.render: its own top camera or a free one)
GYM_CAMERA_LABELS = {"top": "top view", "overview": "overview camera"}


def _views(frames: dict[str, np.ndarray], settings: VideoSettings, size: int, task: str = "") -> list[np.ndarray]:
    """One recording's views at one step, top to bottom in ``settings.cameras``' order, each labelled."""
    if not family_part(task).extra("task_camera", False):  # no task camera, no zoomed window (rl.envs.render._model_cameras)
        return [label_view(frames[c], GYM_CAMERA_LABELS.get(c, c), size) for c in settings.cameras]
    return [label_view(frames[c], settings.camera_label(c), size) for c in settings.cameras]


def _pad(frame: np.ndarray, multiple: int = _MACRO) -> np.ndarray:
    h, w = frame.shape[:2]
    return np.pad(frame, ((0, -h % multiple), (0, -w % multiple), (0, 0)))


def compose_frame(
    recordings: Sequence[dict],
    frames: Sequence[dict[str, np.ndarray]],
    steps: Sequence[int],
    settings: VideoSettings,
    footer: str | None,
) -> np.ndarray:
    """One video frame: per recording a column (label bar, then one labelled view per camera), and
    ``footer`` (the start digest and the score colour scale) below, unless it is ``None``."""
    size = font_size(settings.width)
    cols = []
    for rec, fr, t in zip(recordings, frames, steps):
        word, color = outcome(rec)
        n = int(rec["steps"])
        step = f"step {t}/{n}" + ("  (ended)" if t >= n else "")
        head = text_panel(settings.width, [(rec["label"], FG), (f"episode {rec['episode']}: {word}", color), (step, FG)], size)
        cols.append(np.concatenate([head] + _views(fr, settings, view_font_size(settings.width), rec.get("task", "")), axis=0))
    body = np.concatenate(cols, axis=1)
    if footer is None:
        return _pad(body)
    return _pad(np.concatenate([body, legend(body.shape[1], size, footer, _has_scores(recordings))], axis=0))


def _has_scores(recordings: Sequence[dict]) -> bool:
    return any(r.get("candidates") is not None for r in recordings)


def _footer(recordings: Sequence[dict]) -> str:
    digests = {r.get("start_digest") for r in recordings}
    d = next(iter(digests)) or ""
    if len(recordings) > 1:
        same = "same start in every arm" if len(digests) == 1 else "START STATES DIFFER"
        return f"{same}: state {d[:8]} (digests match)" if len(digests) == 1 else same
    return f"{recordings[0]['task']}, variant {recordings[0]['variant']}" + (f", start state {d[:8]}" if d else ", replayed")


# ------------------------------------------------------------------------------------ files
def write_mp4(frames: Sequence[np.ndarray], path: Path, fps: float) -> Path:
    """H.264 (yuv420p, what browsers play) through imageio-ffmpeg."""
    import imageio.v2 as iio

    path.parent.mkdir(parents=True, exist_ok=True)
    with iio.get_writer(
        path,
        fps=fps,
        codec="libx264",
        pixelformat="yuv420p",
        macro_block_size=_MACRO,
        ffmpeg_log_level="error",
        output_params=["-movflags", "+faststart"],
    ) as w:
        for f in frames:
            w.append_data(f)
    return path


def write_gif(frames: Sequence[np.ndarray], path: Path, fps: float, scale: float) -> Path:
    """A small looping GIF (for markdown, which shows no MP4): every second frame at ``scale``."""
    from PIL import Image

    picked = frames[::2] if len(frames) > 2 else frames
    h, w = frames[0].shape[:2]
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    imgs = [
        Image.fromarray(f).resize(size, Image.Resampling.LANCZOS).quantize(colors=128, method=Image.Quantize.MEDIANCUT)
        for f in picked
    ]
    imgs[0].save(path, save_all=True, append_images=imgs[1:], duration=int(round(2000 / fps)), loop=0, optimize=True)
    return path


def frame_strip(
    recordings: Sequence[dict], rendered: Sequence[list], settings: VideoSettings, count: int = 6, camera: str | None = None
) -> np.ndarray:
    """``count`` labelled frames of each recording (one row each) at the same steps: the decisions
    of the recording that drew candidates (else the longest), where its traces change, and its
    last step (the outcome), then steps spread over the longest recording; a recording that ended
    before a step shows its last frame. From ``camera`` (the overview where rendered: traces read
    best there)."""
    camera = camera or ("overview" if "overview" in settings.cameras else settings.cameras[0])
    lead = max(range(len(recordings)), key=lambda i: (recordings[i].get("candidates") is not None, len(rendered[i])))
    have = [t for t, _ in rendered[lead]]
    nearest = lambda t: min(have, key=lambda s: (s < t, abs(s - t)))  # noqa: E731  (the first rendered step at or after t)
    key_steps = sorted({nearest(int(t)) for t in recordings[lead]["decision_t"].tolist()} | {have[-1]})
    if len(key_steps) > count - 1:  # keep the last (the outcome), spread the decisions over the rest
        pick = np.unique(np.linspace(0, len(key_steps) - 2, count - 1).round().astype(int))
        key_steps = [key_steps[i] for i in pick] + [key_steps[-1]]
    longest = max(t for r in rendered for t, _ in r)
    more = count - len(key_steps)  # the rest of the strip: spread over what the longer arms did after that
    if more > 0 and longest > key_steps[-1]:
        key_steps += [int(t) for t in np.linspace(key_steps[-1], longest, more + 1).round()[1:]]
    steps = sorted(set(key_steps))
    size = font_size(settings.width)
    rows = []
    for rec, frames in zip(recordings, rendered):
        word, color = outcome(rec)
        cells = []
        for t in steps:
            shown, fr = max(((s, f) for s, f in frames if s <= t), key=lambda x: x[0])
            head = text_panel(
                settings.width,
                [
                    (f"{rec['label']}, step {shown}" + (" (ended)" if shown < t else ""), FG),
                    (f"episode {rec['episode']}: {word}", color),
                ],
                size,
            )
            view = label_view(fr[camera], settings.camera_label(camera), view_font_size(settings.width))
            cells.append(np.pad(np.concatenate([head, view], axis=0), ((0, 0), (0, 2), (0, 0))))
        rows.append(np.pad(np.concatenate(cells, axis=1), ((0, 2), (0, 0), (0, 0))))
    strip = np.concatenate(rows, axis=0)
    return np.concatenate([strip, legend(strip.shape[1], size, _footer(recordings), _has_scores(recordings))], axis=0)


def paired_video(
    recordings: Sequence[dict], settings: VideoSettings, out_dir: Path, name: str, footer_in_frame: bool = True
) -> dict:
    """Render ``recordings`` (episodes of one start) side by side into ``out_dir/name.mp4`` (and
    ``name.gif``, ``name_strip.png``, ``name_poster.png``); returns their file names, the frame count
    and size, the ``footer`` text and whether candidates were scored (``scores``: the colour scale
    applies). Without ``footer_in_frame`` the video's frames end at the last camera row (a page
    shows the footer under its player); the frame strip keeps its footer either way."""
    from PIL import Image

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rendered = [render_recording(r, settings) for r in recordings]
    footer = _footer(recordings)
    length = max(len(r) for r in rendered)
    video = []
    for i in range(length):
        picked = [r[min(i, len(r) - 1)] for r in rendered]  # an arm that ended holds its last frame
        video.append(
            compose_frame(
                recordings, [f for _, f in picked], [t for t, _ in picked], settings, footer if footer_in_frame else None
            )
        )
    files = {"mp4": write_mp4(video, out_dir / f"{name}.mp4", settings.fps).name}
    if settings.gif:
        files["gif"] = write_gif(video, out_dir / f"{name}.gif", settings.fps, settings.gif_scale).name
    strip = frame_strip(recordings, rendered, settings)
    Image.fromarray(strip).save(out_dir / f"{name}_strip.png")
    poster = out_dir / f"{name}_poster.png"
    Image.fromarray(video[0]).save(poster)  # the first decision: every candidate drawn, the outcomes in the labels
    files.update(strip=f"{name}_strip.png", poster=poster.name)
    return {
        **files,
        "frames": len(video),
        "width": int(video[0].shape[1]),
        "height": int(video[0].shape[0]),
        "footer": footer,
        "scores": _has_scores(recordings),
    }


def evaluation_videos(
    out: Path, keys_shown: Sequence[str], count: int, settings: VideoSettings, labels: Sequence[str] | None = None
) -> list[dict]:
    """Render the first ``count`` recorded episodes of an evaluation in ``out`` (their recordings in
    ``out/videos/recordings``, one per job key) side by side into ``out/videos``; one dict per
    episode for the report: the episode, its start digest, each arm's outcome, the files (paths
    relative to ``out``) and the footer text, which report.html shows under the player (the
    frames leave it out: a player's controls would cover it there)."""
    folder = Path(out) / "videos"
    items = []
    for e in range(count):
        paths = [recording_path(folder / "recordings", k, e) for k in keys_shown]
        missing = [p.name for p in paths if not p.exists()]
        if missing:
            raise FileNotFoundError(f"episode {e} has no recording {missing} in {folder / 'recordings'}: rerun the evaluation")
        recs = [load_recording(p) for p in paths]
        for rec, label in zip(recs, labels or [r["label"] for r in recs]):
            rec["label"] = label
        info = paired_video(recs, settings, folder, video_name(e), footer_in_frame=False)
        files = {k: f"videos/{info[k]}" for k in ("mp4", "gif", "strip", "poster") if k in info}
        items.append(
            {
                "episode": e,
                "start_digest": recs[0]["start_digest"],
                "same_start": len({r["start_digest"] for r in recs}) == 1,
                "arms": [
                    {
                        "key": r["key"],
                        "label": r["label"],
                        "success": bool(r["success"]),
                        "return": float(r["return"]),
                        "steps": int(r["steps"]),
                    }
                    for r in recs
                ],
                **files,
                "frames": info["frames"],
                "width": info["width"],
                "height": info["height"],
                "footer": info["footer"],
                "scores": info["scores"],
            }
        )
    return items
