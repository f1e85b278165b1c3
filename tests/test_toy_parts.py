"""Another project's critic and policy, registered once, run by name through the commands.

``tests/toy_plugin/toy_parts.py`` registers ``toy_linear`` (a ridge-regression critic) and
``toy_uniform`` (a uniform-chunk policy). A ``dist-info`` written here declares its ``register`` as a
``chunk_rerank.parts`` entry point, as an installed package would, and the commands run as the
README spells them, in subprocesses, on a MuJoCo gymnasium task: collect with the toy policy,
train the toy critic, evaluate the toy policy reranked by it.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

TOY = Path(__file__).parent / "toy_plugin" / "toy_parts.py"
TASK = ["task=gym", "task.id=Reacher-v5", "task.max_episode_steps=16"]


@pytest.fixture(scope="module")
def plugin_env(tmp_path_factory) -> dict[str, str]:
    """An environment whose ``sys.path`` holds the toy module and a ``dist-info`` declaring its entry point."""
    site = tmp_path_factory.mktemp("site")
    shutil.copy(TOY, site / "toy_parts.py")
    info = site / "toy_plugin-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: toy-plugin\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[chunk_rerank.parts]\ntoy = toy_parts:register\n")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    return env


def _script(name: str) -> str:
    """The console script ``name`` of the Python running the tests (the README's command)."""
    return str(Path(sys.executable).parent / name)


def _run(args: list[str], cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess:
    r = subprocess.run([_script(args[0]), *args[1:]], cwd=cwd, env=env, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, f"{args[0]} failed ({r.returncode}):\n{r.stderr[-3000:]}"
    return r


def test_a_registered_critic_and_policy_run_by_name_through_collect_train_and_eval(tmp_path, plugin_env):
    _run(
        [
            "rerank-collect",
            *TASK,
            "policy=toy_uniform",
            "episodes=12",
            "workers=1",
            "envs_per_worker=4",
            "out=data",
            "progress=false",
        ],
        tmp_path,
        plugin_env,
    )
    manifest = json.loads((tmp_path / "data" / "manifest.json").read_text())
    assert manifest["policy"]["name"] == "toy_uniform" and manifest["chunk_len"] == 8  # read off the built policy

    _run(
        [
            "rerank-train-critic",
            "dataset=data",
            "critic=toy_linear",
            "critic.ridge=0.01",
            "within_state.states=0",
            "logger=none",
            "progress=false",
            "out=critic",
        ],
        tmp_path,
        plugin_env,
    )
    ckpt = torch.load(tmp_path / "critic" / "critic.pt", weights_only=True)
    assert ckpt["critic"] == "toy_linear" and ckpt["config"]["ridge"] == 0.01
    assert ckpt["weights"]["w"].abs().sum() > 0  # the toy trainer ran: a fitted, non-zero weight vector
    metrics = json.loads((tmp_path / "critic" / "metrics.json").read_text())
    assert metrics["train_rows"] > 0 and metrics["val_rows"] > 0 and metrics["val_loss"] == metrics["val_loss"]

    _run(
        [
            "rerank-eval",
            *TASK,
            "policy=toy_uniform",
            "critic_path=critic/critic.pt",
            "selector=argmax",
            "episodes=4",
            "n=[4]",
            "oracle_samples=4",
            "modes=[online]",
            "workers=1",
            "envs_per_worker=4",
            "out=eval",
            "progress=false",
        ],
        tmp_path,
        plugin_env,
    )
    report = json.loads((tmp_path / "eval" / "report.json").read_text())
    arms = {row["arm"] for row in report["online"]["arms"]}
    assert arms == {"base", "random", "reranked"}  # no oracle row: a task without a success signal has no pass@N
    rows = [json.loads(line) for line in (tmp_path / "eval" / "episodes.jsonl").read_text().splitlines()]
    reranked = [r for r in rows if r["key"] == "reranked@4"]
    assert sorted(r["episode"] for r in reranked) == [0, 1, 2, 3]
    decisions = sum(r["n_decisions"] for r in reranked)
    assert decisions == 4 * 2 and sum(r["chose_base"] for r in reranked) < decisions  # 16 steps, chunks of 8; the critic picked


def test_the_registered_parts_are_config_options_with_their_schemas_fields(tmp_path, plugin_env):
    r = _run(["rerank-train-critic", "dataset=data", "critic=toy_linear", "--cfg", "job"], tmp_path, plugin_env)
    assert "name: toy_linear" in r.stdout and "ridge: 0.001" in r.stdout
    bad = subprocess.run(
        [_script("rerank-train-critic"), "dataset=data", "critic=toy_linaer"],
        cwd=tmp_path,
        env=plugin_env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert bad.returncode != 0 and "toy_linear" in bad.stderr  # the registered name is offered
    r = _run(["rerank-collect", *TASK, "policy=toy_uniform", "policy.scale=0.5", "--cfg", "job"], tmp_path, plugin_env)
    assert "name: toy_uniform" in r.stdout and "scale: 0.5" in r.stdout
