"""The pipeline on Meta-World at toy size, through the commands: collect, train a critic, evaluate
(online with a paired video, offline, branched), render, and a critic of another task refused."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("metaworld")

TASK = ["task=metaworld", "task.id=assembly-v3", "task.max_episode_steps=60"]
BASE = ["policy=scripted", "policy.noise=0.3", "policy.chunk_len=8", "replan_every=8"]


BIN = Path(sys.executable).parent  # the console scripts, as the README spells the commands


def _run(command: str, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    quiet = [] if command == "rerank-render" else ["progress=false"]
    r = subprocess.run([str(BIN / command), *args, *quiet], capture_output=True, text=True, timeout=900, cwd=cwd)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return r


@pytest.fixture(scope="module")
def assembly(tmp_path_factory):
    """12 noisy-expert episodes of seen goals and an MC critic trained on them."""
    root = tmp_path_factory.mktemp("assembly")
    _run("rerank-collect", *TASK, *BASE, "episodes=12", "workers=1", "envs_per_worker=6", "out=data", cwd=root)
    _run(
        "rerank-train-critic",
        "dataset=data",
        "critic.epochs=2",
        "critic.ensemble_size=2",
        "critic.hidden_sizes=[32,32]",
        "within_state.states=2",
        "within_state.n=3",
        "within_state.rollouts=1",
        "logger=none",
        "out=critic",
        cwd=root,
    )
    return root


def test_collected_data_records_the_chunks_goals_and_states(assembly):
    from rl.data.dataset import EpisodeDataset

    ds = EpisodeDataset.open(assembly / "data")
    m = ds.manifest
    assert m["task"] == "metaworld:assembly-v3" and m["chunk_len"] == 8 and m["replan_every"] == 8
    assert m["variant_ids"] == list(range(50)) and m["episodes"] == 12
    dec = ds.decisions()
    assert tuple(dec["chunk"].shape[1:]) == (8, 4) and "sim_state" in dec.keys()
    assert set(dec["variant"].tolist()) <= set(range(50))
    assert (dec["k"] <= 8).all()


@pytest.mark.slow  # left out of the default run; .ci/run runs it (-m slow)
def test_evaluation_on_unseen_goals_with_a_video_and_branched_figures(assembly):
    import imageio.v2 as iio

    out = assembly / "eval"
    _run(
        "rerank-eval",
        *TASK,
        *BASE,
        "critic_path=critic/critic.pt",
        "episodes=2",
        "n=[3]",
        "oracle_samples=2",
        "modes=[online,offline,branched]",
        "branched.states=2",
        "branched.n=3",
        "branched.rollouts=1",
        "videos=1",
        "video.width=64",
        "video.height=64",
        "video.stride=10",
        "workers=1",
        "envs_per_worker=2",
        f"out={out}",
        f"hydra.run.dir={out}_hydra",
        cwd=assembly,
    )
    report = json.loads((out / "report.json").read_text())
    rows = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    online = [r for r in rows if r["key"] != "branch"]
    assert report["online"]["pairing"]["paired"] and {r["key"] for r in online} >= {"base#0", "reranked@3"}
    from rerank.videos import load_recording

    recordings = sorted((out / "videos" / "recordings").glob("*.pt"))
    assert recordings and all(50 <= load_recording(p)["variant"] < 100 for p in recordings), "evaluation runs the unseen goals"
    assert report["branched"]["states"] <= 2 and "within_state_spearman" in report["branched"]
    (video,) = report["videos"]
    assert video["same_start"] and [a["label"] for a in video["arms"]] == ["base", "reranked-of-3"]
    with iio.get_reader(out / video["mp4"]) as reader:
        assert sum(1 for _ in reader) == video["frames"] > 1
    _run(
        "rerank-render",
        "dataset=data",
        "episodes=[0]",
        "video.width=64",
        "video.height=64",
        "video.stride=10",
        "out=render",
        cwd=assembly,
    )
    assert (assembly / "render" / "episode_00000.mp4").stat().st_size > 0


def test_a_critic_of_another_task_is_refused_before_any_episode(assembly):
    out = assembly / "wrong"
    r = subprocess.run(
        [
            str(BIN / "rerank-eval"),
            "task=metaworld",
            "task.id=pick-place-v3",
            *BASE,
            "critic_path=critic/critic.pt",
            "episodes=2",
            "n=[2]",
            f"out={out}",
            "progress=false",
            f"hydra.run.dir={out}_hydra",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=assembly,
    )
    assert r.returncode != 0
    last = [line for line in r.stderr.strip().splitlines() if line.strip()][-1]
    assert "does not fit this evaluation of metaworld:pick-place-v3" in last and "assembly-v3" in last, last
    assert not (out / "episodes.jsonl").exists() or (out / "episodes.jsonl").read_text() == ""
