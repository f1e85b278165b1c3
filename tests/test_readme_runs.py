"""The README runs top to bottom: its command blocks, in order, in a fresh folder, through the
installed console scripts, at toy sizes, and every command succeeds.

The run itself takes minutes, so it is marked ``readme`` and left out of the README's test
command; ``.ci/installed_package`` runs it against the package installed with ``pip install .``
(``python -m pytest -m readme tests/test_readme_runs.py``). The check that every block is covered
runs in the suite.

The sizes are swapped by the explicit tables below (never by editing the README): ``TOY`` replaces
whole words of a command, ``EXTRA`` sets further overrides per command (replacing the README's
value of the same key where it has one). Sections whose commands take hours at any size that
shows something, or need a cluster, are listed in ``NOT_RUN`` with the reason; every bash block of
the README belongs to a run section or to one of those, so a new block cannot be skipped silently.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent  # the console scripts installed beside this interpreter

#: sections run, in the README's order
RUN = ("The demo", "The pipeline", "See it", "Meta-World", "An SB3 agent", "Data in and out: LeRobot v3.0 and Minari")
#: sections not run, and why
NOT_RUN = {
    "Install": "CI runs it (.ci/run) and this test runs inside what it installed",
    "An SB3 agent as the base": "the measured figures' commands: tens of minutes each even shortened; they compose in test_readme.py",
    "Reproduce": "the measured figures' commands (hours); they compose in test_readme.py",
    "Self-improvement": "rerank-improve rounds of 1,000 episodes; at toy size it runs in .ci/installed_package",
    "Scaling up": "a Ray cluster (ray start on several nodes)",
}

#: whole words of a README command -> their toy size
TOY = {
    "episodes=3000": "episodes=12",
    "episodes=1000": "episodes=6",
    "episodes=200": "episodes=4",
    "episodes=100": "episodes=2",
    "workers=2": "workers=1",
    "envs_per_worker=16": "envs_per_worker=4",
    "envs_per_worker=10": "envs_per_worker=2",
    "n=[4,16]": "n=[2]",
    "n=[16]": "n=[2]",
    "policy.n=16": "policy.n=2",
    "seed=0,1,2": "seed=0",
    "20000": "200",
    "30000": "300",
    "videos=2": "videos=1",
    "episodes=[0,1,2]": "episodes=[0]",
    "episodes=8": "episodes=2",
    "task.max_episode_steps=200": "task.max_episode_steps=60",
}
_VIDEO = ["video.width=64", "video.height=64", "video.stride=10"]
#: further overrides per command (key=value; replaces the command's own value of that key)
EXTRA = {
    "rerank-demo": [
        "collect.episodes=8",
        "train.epochs=1",
        "eval.episodes=2",
        "eval.n=[2]",
        "eval.oracle_samples=2",
        "workers=1",
        "envs_per_worker=4",
        "out=outputs/demo",
    ],
    "rerank-collect": ["envs_per_worker=4", "progress=false"],
    "rerank-train-critic": [
        "critic.epochs=1",
        "within_state.states=2",
        "within_state.n=2",
        "within_state.rollouts=1",
        "logger=none",
        "progress=false",
    ],
    "rerank-train-policy": ["policy.epochs=1", "policy.hidden=32", "policy.blocks=1", "progress=false"],
    "rerank-eval": [
        "oracle_samples=2",
        "envs_per_worker=2",
        "branched.states=1",
        "branched.n=2",
        "branched.rollouts=1",
        "progress=false",
        *_VIDEO,
    ],
    "rerank-render": _VIDEO,
    "rerank-export": [],
    "rerank-import": [],
}


def _sections() -> dict[str, str]:
    text = (ROOT / "README.md").read_text()
    parts = re.split(r"(?m)^#{2,3} (.*)\n", text)
    return {title.strip(): body for title, body in zip(parts[1::2], parts[2::2])}


def _commands(body: str) -> list[str]:
    lines = [ln.split("  #")[0].strip() for b in re.findall(r"```bash\n(.*?)```", body, flags=re.S) for ln in b.splitlines()]
    return [ln for ln in lines if ln and not ln.startswith("#")]


def _toy(line: str) -> list[str]:
    words = [TOY.get(w, w) for w in shlex.split(line)]
    if words[0] == "python":  # a script of the repository (examples/, benchmarks/)
        return [sys.executable, str(ROOT / words[1]), *words[2:]]
    extra = EXTRA[words[0]] if words[0] != "rerank-dik-check" else []
    keys = {e.split("=", 1)[0] for e in extra}
    words = [w for w in words if w.split("=", 1)[0] not in keys] + extra
    return [str(BIN / words[0]), *words[1:]]


def test_every_bash_block_of_the_readme_is_run_or_says_why_not():
    sections = _sections()
    with_commands = {title for title, body in sections.items() if _commands(body)}
    assert with_commands <= set(RUN) | set(NOT_RUN), (
        f"README sections with commands this test neither runs nor skips: {with_commands - set(RUN) - set(NOT_RUN)}"
    )
    assert set(RUN) <= with_commands, f"run sections with no commands: {set(RUN) - with_commands}"
    for title in RUN:
        for line in _commands(sections[title]):
            name = shlex.split(line)[0]
            assert name in EXTRA or name in ("rerank-dik-check", "python"), f"no toy sizes for {name} ({line})"


@pytest.mark.readme  # minutes of real commands: .ci/installed_package runs it against the installed package
@pytest.mark.timeout(3000)
def test_the_readme_runs_top_to_bottom_at_toy_sizes(tmp_path):
    sections = _sections()
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}", "PYTHONPATH": ""}
    ran = []
    for title in RUN:
        for line in _commands(sections[title]):
            cmd = _toy(line)
            print(f"[{title}] {shlex.join(cmd)}", flush=True)  # shown by pytest when the test fails
            r = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900)
            assert r.returncode == 0, f"[{title}] {line}\n  ran as: {shlex.join(cmd)}\n{r.stdout[-2000:]}\n{r.stderr[-3000:]}"
            ran.append(line)
    assert len(ran) >= 15, ran
    for out in (
        "data/lift_scripted/manifest.json",
        "runs/lift_mc/critic.pt",
        "runs/lift_flow/policy.pt",
        "runs/eval_pipeline/report.html",
        "runs/eval_pipeline_flow/report.json",
        "data/lift_reranked/manifest.json",
        "runs/eval_videos/report.html",
        "runs/reacher_mc/critic.pt",
        "runs/eval_reacher_howto/report.json",
        "data/lift_from_minari/manifest.json",
        "outputs/demo/eval/report.html",
        "runs/eval_assembly/report.html",
        "runs/eval_assembly/videos/episode_00000.mp4",
        "runs/eval_assembly_flow/report.json",
    ):
        assert (tmp_path / out).exists(), f"the README's commands did not write {out}"
