"""rerank-render as the README spells it: recorded episodes of a collected dataset replayed (no
policy) into MP4s that decode to one frame per rendered step; one line naming the Debian packages
when no OpenGL backend loads."""

import os
import subprocess
import sys

import imageio.v2 as iio
import pytest

from rl import keys
from rl.data import EpisodeDataset
from rerank.render import dataset_recording
from rerank.videos import video_name


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from rl.data.collection import collect

    out = tmp_path_factory.mktemp("render") / "data"
    collect(
        {
            "task": {"name": "lift_cube", "shaped_reward": False},
            "policy": {
                "name": "scripted",
                "_target_": "rl.policies.scripted.make_scripted",
                "task_name": "lift_cube",
                "noise": 1.0,
                "chunk_len": 16,
            },
            "episodes": 2,
            "workers": 1,
            "envs_per_worker": 2,
            "variant_set": "seen",
            "out": str(out),
            "seed": 4,
            "gamma": 0.99,
            "replan_every": 8,
            "shard_episodes": 8,
            "progress": False,
        }
    )
    return out


def test_rerank_render_replays_dataset_episodes_into_videos(dataset, tmp_path):
    out = tmp_path / "videos"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "rerank.render",
            f"dataset={dataset}",
            "episodes=[0,1]",
            "video.width=64",
            "video.height=64",
            "video.stride=10",
            f"out={out}",
            f"hydra.run.dir={tmp_path}/h",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    steps = EpisodeDataset.open(dataset).steps()
    for e in (0, 1):
        n = int((steps[keys.EPISODE] == e).sum())
        name = video_name(e)  # episode_00000: the name rerank-eval's videos have too
        with iio.get_reader(out / f"{name}.mp4") as reader:
            frames = [f for f in reader]
        assert len(frames) == len(set(range(0, n + 1, 10)) | {n})
        assert frames[0].shape[1] == 64 and frames[0].shape[0] % 16 == 0
        assert name == f"episode_{e:05d}" and (out / f"{name}.gif").exists() and (out / f"{name}_strip.png").exists()
        assert f"episode {e}: {out / f'{name}.mp4'}" in r.stdout


def test_render_dataset_takes_its_schema_instance_or_a_mapping(dataset, tmp_path):
    from rerank.config import Camera, RenderConfig, VideoConfig
    from rerank.render import render_dataset

    video = VideoConfig(width=32, height=32, stride=50, cameras=[Camera.top], gif=False)
    done = render_dataset(RenderConfig(dataset=str(dataset), episodes=[1], out=str(tmp_path / "v"), video=video))
    assert [d["episode"] for d in done] == [1] and (tmp_path / "v" / f"{video_name(1)}.mp4").exists()
    assert done[0]["width"] == 32
    with pytest.raises(ValueError, match=r"^RenderConfig: unknown key 'episodse': did you mean 'episodes'\?$"):
        render_dataset({"dataset": str(dataset), "episodse": [0]})
    with pytest.raises(ValueError, match=r"unknown key 'video.widht': did you mean 'video.width'\?"):
        render_dataset({"dataset": str(dataset), "video": {"widht": 32}})


def test_a_dataset_recording_starts_from_the_saved_state_and_names_missing_episodes(dataset):
    ds = EpisodeDataset.open(dataset)
    rec = dataset_recording(ds, 1)
    first = ds.decisions()[ds.decisions()[keys.EPISODE] == 1][0]
    assert rec["state"] is not None and (rec["state"] == first[keys.SIM_STATE].numpy()).all()
    assert rec["actions"].shape == (rec["steps"], 12) and rec["candidates"] is None
    with pytest.raises(ValueError, match="has no episode 7 .it has 2 episodes, ids 0..1"):
        dataset_recording(ds, 7)


@pytest.mark.skipif(bool(os.environ.get("DISPLAY")), reason="a display is present: GLFW may load, the failure cannot be shown")
def test_rerank_render_without_a_gl_backend_says_which_packages_to_install(dataset, tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["MUJOCO_GL"] = "glfw"
    r = subprocess.run(
        [sys.executable, "-m", "rerank.render", f"dataset={dataset}", f"out={tmp_path}/v", f"hydra.run.dir={tmp_path}/h"],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip() and "GLFWError" not in ln and "warnings.warn" not in ln]
    assert lines[-1].startswith("rerank-render: error: no OpenGL backend loads"), r.stderr[-1500:]
    assert "apt-get install -y libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri" in lines[-1] and "libosmesa6" in lines[-1]
    assert not (tmp_path / "v").exists()
