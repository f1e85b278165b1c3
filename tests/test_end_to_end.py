"""The smallest whole pipeline, through the real commands: collect 4 episodes, train 1 epoch,
rerank 2 paired episodes, then resume the evaluation without redoing a finished episode."""

import json
import subprocess
import sys


def _run(args, timeout=300):
    r = subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return r


def test_collect_train_rerank_resume(tmp_path):
    data, critic, ev = tmp_path / "data", tmp_path / "critic", tmp_path / "eval"
    _run(
        [
            "rl.collect",
            "task=lift_cube",
            "episodes=4",
            "workers=1",
            "envs_per_worker=4",
            f"out={data}",
            "progress=false",
            f"hydra.run.dir={tmp_path}/h1",
        ]
    )
    _run(
        [
            "rl.train",
            "critic=mc",
            f"dataset={data}",
            "critic.epochs=1",
            "critic.ensemble_size=2",
            "split_by=episode",
            "val_fraction=0.25",
            f"out={critic}",
            "progress=false",
            "logger=none",
            f"hydra.run.dir={tmp_path}/h2",
        ]
    )
    assert (critic / "critic.pt").exists() and json.loads((critic / "metrics.json").read_text())["epochs"] == 1
    args = [
        "rerank.evaluate",
        "task=lift_cube",
        f"critic_path={critic}/critic.pt",
        "episodes=2",
        "n=[2]",
        "oracle_samples=2",
        "modes=[online,offline]",
        "workers=1",
        "envs_per_worker=2",
        f"out={ev}",
        "progress=false",
        f"hydra.run.dir={tmp_path}/h3",
    ]
    _run(args)
    report = json.loads((ev / "report.json").read_text())
    arms = {(a["arm"], a["n"]) for a in report["online"]["arms"]}
    assert {("base", 1), ("oracle", 2), ("random", 2), ("reranked", 2)} <= arms
    assert "spearman" in report["offline"]
    for png in ("success_vs_n.png", "pred_vs_observed.png", "calibration.png"):
        assert (ev / png).stat().st_size > 1000
    rows_before = (ev / "episodes.jsonl").read_text().count("\n")
    _run(args)
    assert (ev / "episodes.jsonl").read_text().count("\n") == rows_before, "a resumed evaluation redid finished episodes"

    # the reranked policy is collected like any other, with its per-decision diagnostics
    reranked = tmp_path / "reranked"
    _run(
        [
            "rl.collect",
            "task=lift_cube",
            "policy=reranked",
            f"policy.critic_path={critic}/critic.pt",
            "policy.n=4",
            "episodes=2",
            "workers=1",
            "envs_per_worker=2",
            f"out={reranked}",
            "progress=false",
            f"hydra.run.dir={tmp_path}/h4",
        ]
    )
    from rl.data import EpisodeDataset

    ds = EpisodeDataset.open(reranked)
    dec = ds.decisions()
    info = dec["info"]
    assert info["candidate_mean"].shape[1:] == (4,) and ((info["chosen_index"] >= 0) & (info["chosen_index"] < 4)).all()
    assert int(info["fallback"].sum()) == 0
    assert "dik_position_error" in ds.steps().keys()
