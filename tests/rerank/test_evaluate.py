"""Evaluation bookkeeping: online summary by hand, torn-log recovery."""

import json

import pytest

from rerank.eval_online import summarise_online
from rerank.result_log import ResultLog


def _rows(key, outcomes):
    return [{"key": key, "episode": i, "success": bool(s), "return": float(s)} for i, s in enumerate(outcomes)]


def test_online_summary_by_hand():
    base = [1, 0, 0, 0]
    rep1 = [0, 1, 0, 0]
    rer = [1, 1, 1, 0]
    rows = _rows("base#0", base) + _rows("base#1", rep1) + _rows("reranked@2", rer) + _rows("random@2", [0, 0, 1, 0])
    out = summarise_online(rows, episodes=4, ns=[2], m=2)
    arms = {(a["arm"], a["n"]): a for a in out["arms"]}
    assert arms[("base", 1)]["success_rate"] == 0.25
    # pass@2 from 2 samples = any success: starts 0 and 1 -> 0.5
    assert arms[("oracle", 2)]["success_rate"] == 0.5
    assert arms[("reranked", 2)]["success_rate"] == 0.75
    # headroom (0.75 - 0.25) / (0.5 - 0.25) = 2.0: reranking beat the oracle estimate
    assert out["headroom_captured"]["2"] == pytest.approx(2.0)
    # McNemar: base fails & reranked succeeds on starts 1, 2; no reverse pairs -> exact p = 2 * 0.5^2
    assert out["mcnemar_p"]["2"] == pytest.approx(0.5)
    vs = {c["arm"]: c for c in out["vs_base"]}
    assert vs["reranked"]["mcnemar_test"] == "exact" and vs["reranked"]["mcnemar_p"] == out["mcnemar_p"]["2"]
    assert arms[("base", 1)]["ci_low"] < 0.25 < arms[("base", 1)]["ci_high"]


def test_every_jobs_start_digests_are_in_the_summary():
    """One digest per episode for every arm and oracle replicate (null where a job lacks the
    episode), so pairing can be checked from report.json alone; ``pairing`` still summarises it."""
    rows = []
    for key, digests in (("base#0", "abcd"), ("base#1", "abcd"), ("reranked@2", "abxd"), ("random@2", "ab")):
        rows += [{"key": key, "episode": i, "success": False, "return": 0.0, "start_digest": d} for i, d in enumerate(digests)]
    out = summarise_online(rows, episodes=4, ns=[2], m=2)
    assert out["start_digests"] == {
        "base#0": list("abcd"),
        "base#1": list("abcd"),
        "random@2": ["a", "b", None, None],
        "reranked@2": list("abxd"),
    }
    assert out["pairing"] == {"paired": False, "checked_episodes": 4, "jobs": 4, "mismatched_episodes": [2]}
    unpaired = [e for e in range(4) if len({d[e] for d in out["start_digests"].values()} - {None}) > 1]
    assert unpaired == out["pairing"]["mismatched_episodes"]


# ----------------------------------------------------------------------------- the typed config
def test_evaluate_refuses_an_unknown_key_in_a_mapping_with_a_close_match(tmp_path):
    from rerank.evaluate import evaluate

    with pytest.raises(ValueError, match=r"^EvaluateConfig: unknown key 'episods': did you mean 'episodes'\?$"):
        evaluate(
            {
                "task": {"name": "lift_cube"},
                "policy": {"name": "scripted"},
                "critic_path": "random",
                "episods": 3,
                "out": str(tmp_path / "e"),
            }
        )
    with pytest.raises(ValueError, match=r"unknown key 'policy.nois': did you mean 'policy.noise'\?"):
        evaluate(
            {
                "task": {"name": "lift_cube"},
                "policy": {"name": "scripted", "nois": 0.5},
                "critic_path": "random",
                "out": str(tmp_path / "e"),
            }
        )
    assert not (tmp_path / "e").exists(), "nothing is written for a refused config"


@pytest.mark.parametrize("form", ["typed", "mapping"])
def test_evaluate_takes_its_schema_instance_or_a_mapping(form, tmp_path):
    """Both forms get as far as the critic checkpoint (missing here) before any episode runs."""
    from rl.cli import compose
    from rl.config import plain
    from rerank.config import EvaluateConfig
    from rerank.evaluate import evaluate

    cfg = compose(
        "evaluate",
        ["task=lift_cube", "policy=scripted", f"critic_path={tmp_path}/none.pt", f"out={tmp_path}/e", "progress=false"],
    )
    assert isinstance(cfg, EvaluateConfig)
    with pytest.raises(FileNotFoundError, match="no critic checkpoint at .*none.pt"):
        evaluate(cfg if form == "typed" else plain(cfg))
    assert not (tmp_path / "e" / "episodes.jsonl").exists()


def test_the_arms_policies_are_typed_configs_over_the_base():
    from rl.cli import compose
    from rl.config import plain
    from rerank.config import RerankedPolicyConfig
    from rl.policies.config import ScriptedPolicyConfig
    from rerank.arms import arm_policy

    cfg = compose("evaluate", ["task=lift_cube", "policy=scripted", "critic_path=c.pt", "selector={name:lcb,kappa:2.0}"])
    base, mode = arm_policy(cfg, "base", 1, chunk_len=16), arm_policy(cfg, "mode", 1, chunk_len=16)
    assert isinstance(base.config, ScriptedPolicyConfig) and base.config == mode.config == cfg.policy
    assert (base.deterministic, mode.deterministic) == (False, True)
    reranked = arm_policy(cfg, "reranked", 4, chunk_len=8).config
    assert isinstance(reranked, RerankedPolicyConfig) and reranked.base == plain(cfg.policy)
    assert (reranked.critic_path, reranked.n, reranked.selector, reranked.chunk_len) == (
        "c.pt",
        4,
        {"name": "lcb", "kappa": 2.0},
        8,
    )
    random = arm_policy(cfg, "random", 4, chunk_len=8).config
    assert (random.critic_path, random.selector, random.include_mode) == ("random", "argmax", False)
    assert arm_policy(cfg, "reranked", 2, chunk_len=16, include_mode=True, selector="argmax").config.include_mode


def test_result_log_survives_a_torn_last_line(tmp_path):
    path = tmp_path / "episodes.jsonl"
    path.write_text(json.dumps({"key": "base#0", "episode": 0, "success": True, "return": 1.0}) + "\n" + '{"key": "base#0", "epi')
    log = ResultLog(path)
    assert log.done("base#0") == {0}
    log.append({"key": "base#0", "episode": 1, "success": False, "return": 0.0})
    log.close()
    again = ResultLog(path)
    assert again.done("base#0") == {0, 1}
    again.close()


# ----------------------------------------------------------------------------- through the real command
import subprocess  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402


@pytest.fixture(scope="module")
def lift_critic(tmp_path_factory):
    """A small MC critic trained on 24 scripted lift episodes (seen variants)."""
    from rl.data.collection import collect
    from rl.critics.fit import train_critic_from_config

    root = tmp_path_factory.mktemp("lift")
    data = collect(
        {
            "task": {"name": "lift_cube", "shaped_reward": False},
            "policy": {
                "name": "scripted",
                "_target_": "rl.policies.scripted.make_scripted",
                "task_name": "lift_cube",
                "noise": 1.0,
                "chunk_len": 16,
            },
            "episodes": 24,
            "workers": 1,
            "envs_per_worker": 8,
            "variant_set": "seen",
            "out": str(root / "data"),
            "seed": 0,
            "gamma": 0.99,
            "replan_every": 8,
            "shard_episodes": 8,
            "progress": False,
        }
    )
    path, _ = train_critic_from_config(
        {
            "critic": {"name": "mc", "epochs": 2, "ensemble_size": 2, "hidden_sizes": [32, 32]},
            "dataset": str(data),
            "within_state": {"states": 0},
            "split_by": "episode",
            "val_fraction": 0.25,
            "logger": "none",
            "progress": False,
            "torch_threads": 1,
            "out": str(root / "critic"),
        }
    )
    return Path(path)


def _eval(critic: Path, out: Path, *extra: str) -> dict:
    args = [
        sys.executable,
        "-m",
        "rerank.evaluate",
        "task=lift_cube",
        f"critic_path={critic}",
        "episodes=4",
        "n=[2]",
        "oracle_samples=2",
        "modes=[online,offline,branched]",
        "branched.states=2",
        "branched.n=3",
        "branched.rollouts=1",
        "workers=2",
        "envs_per_worker=2",
        f"out={out}",
        "progress=false",
        f"hydra.run.dir={out}_hydra",
        *extra,
    ]
    r = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    text = (out / "report.json").read_text()
    return json.loads(text, parse_constant=lambda c: pytest.fail(f"report.json holds the non-JSON literal {c}"))


@pytest.mark.slow  # left out of the default run; .ci/run runs it (-m slow)
def test_two_evaluations_with_one_config_give_identical_figures_and_paired_starts(lift_critic, tmp_path):
    first = _eval(lift_critic, tmp_path / "a")
    second = _eval(lift_critic, tmp_path / "b")
    for section in ("online", "offline", "offline_by_critic", "branched", "branched_by_critic", "hashes"):
        assert first[section] == second[section], f"{section} differs between two identical evaluations"
    online = first["online"]
    assert online["pairing"] == {"paired": True, "checked_episodes": 4, "jobs": 4, "mismatched_episodes": []}
    # every arm and oracle replicate started episode e from the same state, and the starts differ
    rows = [json.loads(line) for line in (tmp_path / "a" / "episodes.jsonl").read_text().splitlines()]
    keys_of = {r["key"] for r in rows if r["key"] != "branch"}
    assert keys_of == {"base#0", "base#1", "random@2", "reranked@2"}
    by_episode = {}
    for r in rows:
        if r["key"] != "branch":
            by_episode.setdefault(r["episode"], set()).add(r["start_digest"])
    assert all(len(d) == 1 for d in by_episode.values()) and len({d.pop() for d in by_episode.values()}) == 4
    assert online["start_digests"] == {
        k: [next(r["start_digest"] for r in rows if r["key"] == k and r["episode"] == e) for e in range(4)] for k in keys_of
    }
    # returns are labelled, and every arm is compared with base on the same starts
    base = next(a for a in online["arms"] if a["arm"] == "base")
    assert {"mean_return", "mean_discounted_return", "return_ci_low", "return_ci_high"} <= set(base)
    assert {(c["arm"], c["n"]) for c in online["vs_base"]} == {("random", 2), ("reranked", 2)}
    br = first["branched"]
    assert br["states"] <= 2 and br["informative_states"] + br["constant_truth_states"] == br["states"]
    assert br["examined_states"] >= br["states"] and "top1_agreement_ci" in br


@pytest.mark.slow  # left out of the default run; .ci/run runs it (-m slow)
def test_a_safe_reranker_that_is_never_sure_replays_the_base_episode_for_episode(lift_critic, tmp_path):
    """Common random numbers: every arm draws from the base arm's noise, and a reranker's candidate 0
    is the base's own draw, so a safe selector that never trusts the critic (kappa huge) executes
    exactly the base's episodes; an extra selector adds its own arm of the same N."""
    report = _eval(
        lift_critic,
        tmp_path / "s",
        "selector={name:safe,kappa:1e9}",
        "extra_selectors=[argmax]",
        "modes=[online]",
        "oracle_samples=1",
    )
    rows = [json.loads(line) for line in (tmp_path / "s" / "episodes.jsonl").read_text().splitlines()]
    by = {(r["key"], r["episode"]): r for r in rows}
    for e in range(4):
        base, safe = by[("base#0", e)], by[("reranked@2", e)]
        assert (safe["return"], safe["steps"], safe["success"]) == (base["return"], base["steps"], base["success"])
        assert safe["chose_base"] == safe["n_decisions"] > 0
        assert ("reranked/argmax@2", e) in by
    arms = {a["arm"]: a for a in report["online"]["arms"]}
    assert arms["reranked"]["chose_base_fraction"] == 1.0 and 0.0 <= arms["reranked"]["kept_base_fraction"] <= 1.0
    assert arms["reranked/argmax"]["chose_base_fraction"] < 1.0  # the critic's own picks, not all candidate 0


def test_a_critic_for_another_task_is_refused_before_any_episode(lift_critic, tmp_path):
    out = tmp_path / "wrong"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "rerank.evaluate",
            "task=reach",
            f"critic_path={lift_critic}",
            "episodes=2",
            "n=[2]",
            f"out={out}",
            "progress=false",
            f"hydra.run.dir={out}_hydra",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode != 0
    last = [line for line in r.stderr.strip().splitlines() if line.strip()][-1]
    assert "does not fit this evaluation of reach" in last and "lift_cube" in last, last
    assert not (out / "episodes.jsonl").exists() or (out / "episodes.jsonl").read_text() == ""


def test_summary_without_a_success_signal_compares_returns_only():
    rows = _rows("base#0", [0, 0, 0, 0]) + _rows("reranked@2", [0, 0, 0, 0])
    for r, ret in zip(rows, [1.0, 2.0, 3.0, 4.0, 2.0, 2.5, 3.5, 5.0]):
        r["return"] = ret
    out = summarise_online(rows, episodes=4, ns=[2], m=1, has_success=False)
    assert all(a["success_rate"] is None for a in out["arms"]) and not any(a["arm"] == "oracle" for a in out["arms"])
    (cmp,) = out["vs_base"]
    assert cmp["return_difference"] == pytest.approx(0.75) and cmp["mcnemar_p"] is None
    assert cmp["return_diff_ci_low"] < 0.75 < cmp["return_diff_ci_high"]


@pytest.mark.slow  # left out of the default run; .ci/run runs it (-m slow)
def test_eval_videos_show_the_paired_episodes_the_tables_count(lift_critic, tmp_path):
    import imageio.v2 as iio

    out = tmp_path / "v"
    args = [
        sys.executable,
        "-m",
        "rerank.evaluate",
        "task=lift_cube",
        f"critic_path={lift_critic}",
        "episodes=2",
        "n=[2]",
        "oracle_samples=1",
        "modes=[online]",
        "random_arm=false",
        "videos=1",
        "video.width=64",
        "video.height=64",
        "video.stride=8",
        "workers=1",
        "envs_per_worker=2",
        f"out={out}",
        "progress=false",
        f"hydra.run.dir={out}_hydra",
    ]
    r = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    report = json.loads((out / "report.json").read_text())
    rows = {(x["key"], x["episode"]): x for x in map(json.loads, (out / "episodes.jsonl").read_text().splitlines())}
    assert len(rows) == 4, "each arm ran each start once (the video episode is not counted twice)"
    (video,) = report["videos"]
    assert video["episode"] == 0 and video["same_start"]
    assert video["start_digest"] == rows[("base#0", 0)]["start_digest"] == rows[("reranked@2", 0)]["start_digest"]
    assert [(a["label"], a["success"], a["steps"]) for a in video["arms"]] == [
        ("base", rows[("base#0", 0)]["success"], rows[("base#0", 0)]["steps"]),
        ("reranked-of-2", rows[("reranked@2", 0)]["success"], rows[("reranked@2", 0)]["steps"]),
    ]
    per = report["online"]["per_episode"]
    assert [p["episode"] for p in per] == [0, 1] and per[0]["start_digest"] == video["start_digest"]
    with iio.get_reader(out / video["mp4"]) as reader:
        assert sum(1 for _ in reader) == video["frames"]
    page = (out / "report.html").read_text()
    assert 'id="video-0"' in page and f'src="{video["mp4"]}"' in page and 'href="#video-0"' in page
    assert f'<img src="{video["gif"]}"' in page and page.count('<tr><td class="r">') >= 2
    assert "![episode 0" in (out / "report.md").read_text() and (out / video["gif"]).exists()

    # a rerun whose reranked recording is gone runs that episode again for it alone: counted once still
    recording = out / "videos" / "recordings" / "e00000_reranked_2.pt"
    recording.unlink()
    r = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert recording.exists() and len((out / "episodes.jsonl").read_text().splitlines()) == 4
    assert json.loads((out / "report.json").read_text())["videos"][0]["arms"] == video["arms"]


# ----------------------------------------------------------------------------- interrupts
@pytest.mark.slow  # left out of the default run; .ci/run runs it (-m slow)
def test_an_interrupted_evaluation_keeps_its_finished_episodes_says_one_line_and_a_rerun_completes(lift_critic, tmp_path):
    """Ctrl-C (SIGINT to the command's group, workers included) once episodes.jsonl holds 3 rows:
    status 130, one line naming the rows kept, a log of whole lines only, and the same command run
    again adds exactly the missing episodes and writes the report."""
    import signal

    from tests.interrupting import HANG_GUARD_S, said, signal_when, start

    out = tmp_path / "e"
    log = out / "episodes.jsonl"
    cmd = [
        sys.executable,
        "-m",
        "rerank.evaluate",
        "task=lift_cube",
        f"critic_path={lift_critic}",
        "episodes=6",
        "n=[2]",
        "oracle_samples=2",
        "modes=[online]",
        "workers=2",
        "envs_per_worker=2",
        f"out={out}",
        "progress=true",
        f"hydra.run.dir={out}_hydra",
    ]
    jobs = 4  # base, reranked-of-2, random-of-2, the oracle's second base replicate
    seen: list[int] = []

    def three_rows() -> bool:
        seen[:] = [log.read_text().count("\n") if log.exists() else 0]
        return seen[0] >= 3

    proc = start(cmd, tmp_path / "stdout")
    stderr = signal_when(proc, three_rows, signal.SIGINT, group=True)
    assert proc.returncode == 130, stderr[-3000:]
    text = log.read_text()
    assert text.endswith("\n"), "no partial line"
    kept = [json.loads(line) for line in text.splitlines()]
    lines = said(stderr, "online episodes")
    assert lines == [
        f"rerank-eval: interrupted: {len(kept)} finished episodes kept in {log}; rerun the same command to resume"
    ], lines
    assert seen[0] <= len(kept) < 6 * jobs and not (out / "report.json").exists()
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=HANG_GUARD_S)
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    rows = [json.loads(line) for line in log.read_text().splitlines()]
    assert rows[: len(kept)] == kept, "the rerun appends to the kept rows"
    assert sorted((r["key"], r["episode"]) for r in rows) == sorted(
        (k, e) for k in ("base#0", "base#1", "random@2", "reranked@2") for e in range(6)
    ), "each episode exactly once"
    report = json.loads((out / "report.json").read_text())
    assert {a["arm"]: a["episodes"] for a in report["online"]["arms"]} == {"base": 6, "oracle": 6, "random": 6, "reranked": 6}
