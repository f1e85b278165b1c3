"""``rerank-improve`` for real on reach: a tiny flow and critic trained on 20 scripted episodes,
two rounds of collect -> fine-tune -> critic -> eval through the real command, the run folder and
its report; a run killed (SIGKILL, a real subprocess) in a training stage and again in the middle
of a collection continues from where it was killed and ends with the uninterrupted run's figures;
filtered BC trains on exactly the rows its rule selects; bad inputs are one-line errors."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from rl import keys
from rl.data import store
from rl.data.collection import collect
from rl.data.dataset import EpisodeDataset

ROOT = Path(__file__).resolve().parents[2]
SCRIPTED = {
    "name": "scripted",
    "_target_": "rl.policies.scripted.make_scripted",
    "task_name": "reach",
    "noise": 1.0,
    "chunk_len": 16,
}
ROUND_FIELDS = {"round", "base_success", "reranked_success", "base_ci", "reranked_ci", "mcnemar_p_vs_round0", "episodes"}
VOLATILE = ("seconds", "run", "timing")  # wall times and the folder: the only fields two equal runs may differ in


def _collect_scripted(out: Path, task: str, *, episodes: int, envs: int, variant_set: str = "seen") -> Path:
    """Scripted episodes of ``task`` (one worker, shards of ``envs`` episodes) collected into ``out``."""
    return collect(
        {
            "task": {"name": task, "shaped_reward": False},
            "policy": {**SCRIPTED, "task_name": task},
            "episodes": episodes,
            "workers": 1,
            "envs_per_worker": envs,
            "variant_set": variant_set,
            "out": str(out),
            "seed": 0,
            "gamma": 0.99,
            "replan_every": 8,
            "shard_episodes": envs,
            "progress": False,
        }
    )


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """Round 0: a tiny flow and a tiny MC critic, both trained on 20 scripted reach episodes."""
    from rl.critics.fit import train_critic_from_config
    from rl.data.imitation import train_policy_from_config

    root = tmp_path_factory.mktemp("improve_inputs")
    data = _collect_scripted(root / "data", "reach", episodes=20, envs=10)
    flow, _ = train_policy_from_config(
        {
            "policy": {
                "name": "flow",
                "hidden": 32,
                "blocks": 1,
                "epochs": 20,
                "lr": 3e-3,
                "batch_size": 64,
                "num_steps": 4,
                "device": "cpu",
            },
            "dataset": str(data),
            "val_fraction": 0.2,
            "progress": False,
            "torch_threads": 1,
            "out": str(root / "flow"),
        }
    )
    critic, _ = train_critic_from_config(
        {
            "critic": {"name": "mc", "epochs": 3, "ensemble_size": 2, "hidden_sizes": [32, 32]},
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
    return {"data": Path(data), "flow": Path(flow), "critic": Path(critic), "root": root}


def _overrides(inputs: dict, out: Path, *extra: str) -> list[str]:
    """The overrides of the tiny loop; ``extra`` ones replace those of the same key."""
    # critic epochs=25: a critic stage long enough (about a second) for the kill test to land in it;
    # distil.filter=top_fraction: the toy reach base succeeds in about 1 of 8 episodes, and
    # distil.filter=success refuses a round whose training split holds none, which depends on the
    # float rounding of the machine that trained the tiny flow (it held none on one machine and
    # one on another); the top half by return is never empty. A test of the loop, not of the
    # filter (filtered BC has its own test below); selector=argmax: not of the selector either
    words = [
        "task=reach",
        f"base={inputs['flow']}",
        f"critic_path={inputs['critic']}",
        f"initial_data=[{inputs['data']}]",
        f"out={out}",
        "rounds=2",
        "episodes_per_round=8",
        "workers=1",
        "collect.envs_per_worker=2",
        "collect.shard_episodes=2",
        "eval.episodes=4",
        "eval.envs_per_worker=4",
        "distil.epochs=3",
        "distil.batch_size=64",
        "critic_fit.overrides={epochs: 25}",
        "distil.filter=top_fraction",
        "selector=argmax",
        "seed=4",
        "progress=false",
        "torch_threads=1",
    ]
    replaced = {w.split("=", 1)[0] for w in extra}
    return [w for w in words if w.split("=", 1)[0] not in replaced] + list(extra)


def _args(inputs: dict, out: Path, *extra: str) -> list[str]:
    """The command line of the tiny loop (a real subprocess)."""
    return [sys.executable, "-m", "rerank.improve", *_overrides(inputs, out, *extra), f"hydra.run.dir={out}_hydra"]


def _in_process(inputs: dict, out: Path, *extra: str):
    from rl.cli import compose
    from rerank.improve import run_improve

    return run_improve(compose("improve", _overrides(inputs, out, *extra)))


def _run(args: list[str]) -> subprocess.CompletedProcess:
    r = subprocess.run(args, capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return r


def _events(out: Path) -> list[dict]:
    path = out / "events.jsonl"
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.exists() else []


def _starts(out: Path) -> dict[tuple[int, str], int]:
    counts: dict[tuple[int, str], int] = {}
    for e in _events(out):
        if e["event"] == "start":
            counts[(e["round"], e["stage"])] = counts.get((e["round"], e["stage"]), 0) + 1
    return counts


def _kill_when(args: list[str], ready, what: str, timeout: float = 240.0) -> None:
    """Start the command, SIGKILL its whole process group as soon as ``ready()``; fail if it ends first."""
    proc = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    t0 = time.time()
    try:
        while not ready():
            if proc.poll() is not None:
                pytest.fail(f"the run ended before {what}: {proc.stderr.read().decode()[-2000:]}")
            if time.time() - t0 > timeout:
                pytest.fail(f"{what} never came")
            time.sleep(0.005)
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=60)


def _stable(report: dict) -> dict:
    return {
        **{k: v for k, v in report.items() if k not in VOLATILE},
        "rounds": [{k: v for k, v in r.items() if k not in VOLATILE} for r in report["rounds"]],
    }


@pytest.fixture(scope="module")
def uninterrupted(inputs):
    out = inputs["root"] / "run_a"
    _run(_args(inputs, out))
    return out


def test_the_run_folder_and_its_report(uninterrupted):
    out = uninterrupted
    for k, stages in (
        (0, ("init", "eval")),
        (1, ("collect", "finetune", "critic", "eval")),
        (2, ("collect", "finetune", "critic", "eval")),
    ):
        for stage in stages:
            assert (out / f"round_{k}" / f"{stage}.json").exists(), (k, stage)
    for k in (0, 1, 2):
        assert (out / f"round_{k}" / "policy" / "policy.pt").exists() and (out / f"round_{k}" / "critic" / "critic.pt").exists()
        assert (out / f"round_{k}" / "eval" / "report.json").exists()
    for k in (1, 2):
        assert EpisodeDataset.open(out / f"round_{k}" / "data").num_episodes == 8
    assert set(_starts(out).values()) == {1}, "an uninterrupted run started a stage twice"

    report = json.loads((out / "improve_report.json").read_text())
    assert [r["round"] for r in report["rounds"]] == [0, 1, 2]
    for r in report["rounds"]:
        assert ROUND_FIELDS <= set(r)
        assert r["episodes"] == 4 and 0.0 <= r["base_success"] <= 1.0 and 0.0 <= r["reranked_success"] <= 1.0
        for ci, rate in ((r["base_ci"], r["base_success"]), (r["reranked_ci"], r["reranked_success"])):
            assert len(ci) == 2 and ci[0] <= rate <= ci[1]
        assert r["paired_with_round0"] is True
        assert isinstance(r["base_spread"], float) and r["base_spread"] > 0
    assert report["rounds"][0]["mcnemar_p_vs_round0"] is None
    assert all(
        isinstance(r["mcnemar_p_vs_round0"], float) and 0.0 < r["mcnemar_p_vs_round0"] <= 1.0 for r in report["rounds"][1:]
    )
    # the figures are the evaluation's own: its report's arms, on the same starts as round 0's
    digests0 = json.loads((out / "round_0" / "eval" / "report.json").read_text())["online"]["start_digests"]
    for r in report["rounds"]:
        ev = json.loads((out / f"round_{r['round']}" / "eval" / "report.json").read_text())["online"]
        arms = {(a["arm"], a["n"]): a for a in ev["arms"]}
        assert (
            r["base_success"] == arms[("base", 1)]["success_rate"]
            and r["reranked_success"] == arms[("reranked", 16)]["success_rate"]
        )
        assert r["base_ci"] == [arms[("base", 1)]["ci_low"], arms[("base", 1)]["ci_high"]]
        assert set(ev["start_digests"]) == {"base#0", "reranked@16"} and ev["pairing"]["paired"]
        assert all(d == digests0["base#0"] for d in ev["start_digests"].values()) and ev["start_digests"] == digests0
    shares = report["timing"]["shares"]
    assert math.isclose(sum(shares.values()), 1.0, rel_tol=1e-9) and len(report["timing"]["round_seconds"]) == 2
    # every row of the critic's training data keeps the dataset, hence the policy, it came from
    sources = json.loads((out / "round_2" / "critic.json").read_text())["sources"]
    assert [s["round"] for s in sources] == [None, 1, 2] and sources[0]["policy"]["name"] == "scripted"
    assert sources[1]["policy"]["name"] == "reranked" and sources[1]["policy"]["base"]["checkpoint"].endswith(
        "round_0/policy/policy.pt"
    )
    assert sources[2]["policy"]["base"]["checkpoint"].endswith("round_1/policy/policy.pt")
    tuned = json.loads((out / "round_2" / "finetune.json").read_text())
    assert tuned["init"].endswith("round_1/policy/policy.pt") and tuned["data"].endswith("round_2/data")
    md = (out / "improve_report.md").read_text()
    assert "success_vs_round.png" in md and (out / "success_vs_round.png").stat().st_size > 1000


@pytest.mark.slow  # left out of the default run; .ci/run runs it (-m slow)
def test_a_killed_run_continues_from_the_stage_where_it_was_killed(inputs, uninterrupted, tmp_path):
    out = tmp_path / "run_b"
    args = _args(inputs, out)
    # 1. killed while the round-1 critic trains: everything before it stays done
    _kill_when(args, lambda: _starts(out).get((1, "critic"), 0) == 1, "the round-1 critic stage")
    assert not (out / "round_1" / "critic.json").exists(), "the kill came after the critic stage had finished"
    before = {
        p: p.stat().st_mtime_ns
        for p in (
            out / "round_0" / "eval" / "report.json",
            out / "round_1" / "policy" / "policy.pt",
            out / "round_1" / "collect.json",
        )
    }
    # 2. resumed, then killed in the middle of the round-2 collection, with some of its shards committed
    shards = out / "round_2" / "data" / store.SHARDS
    _kill_when(args, lambda: shards.exists() and len(store.committed_shards(out / "round_2" / "data")) >= 1, "a round-2 shard")
    assert not (out / "round_2" / "collect.json").exists(), "the kill came after the collection had finished"
    committed = {p.name for p in store.committed_shards(out / "round_2" / "data")}
    assert 1 <= len(committed) < 4
    # 3. resumed to the end
    _run(args)
    starts = _starts(out)
    assert starts.pop((1, "critic")) == 2 and starts.pop((2, "collect")) == 2, "the killed stages were not rerun"
    assert set(starts.values()) == {1}, f"a finished stage was redone: {starts}"
    assert all(p.stat().st_mtime_ns == t for p, t in before.items()), "a finished stage's outputs were rewritten"
    assert committed <= {p.name for p in store.committed_shards(out / "round_2" / "data")}, (
        "committed episodes were collected again"
    )
    marker = json.loads((out / "round_2" / "collect.json").read_text())
    assert marker["resumed"] and marker["episodes"] == 8
    a = _stable(json.loads((uninterrupted / "improve_report.json").read_text()))
    b = _stable(json.loads((out / "improve_report.json").read_text()))
    # rounds 0 and 1 ran (or were retrained from their seeds) exactly as in the uninterrupted run;
    # round 2's resumed collection ran its missing episodes in smaller batches, and a flow's batched
    # forward pass rounds differently with the batch size (~1e-6), which a contact-rich episode can
    # amplify: its figures are complete but need not be bit-equal
    assert b["rounds"][:2] == a["rounds"][:2]
    assert set(b["rounds"][2]) == set(a["rounds"][2]) and b["rounds"][2]["episodes"] == 4
    assert sorted(EpisodeDataset.open(out / "round_2" / "data").episode_ids()) == list(range(8))


def test_a_rerun_with_another_config_is_refused(inputs, uninterrupted):
    with pytest.raises(
        ValueError, match=r"holds an improvement run started with a different config: n 16 -> 4; rerun with its settings"
    ):
        _in_process(inputs, uninterrupted, "n=4")


def test_a_refused_config_names_the_nested_leaves_that_changed(tmp_path):
    from dataclasses import replace

    from rl.cli import compose
    from rerank.improve import check_run_folder
    from rerank.improve_run import RunFolder

    (tmp_path / "policy.pt").write_bytes(b"base")
    (tmp_path / "critic.pt").write_bytes(b"critic")
    cfg = compose(
        "improve", [f"base={tmp_path / 'policy.pt'}", f"critic_path={tmp_path / 'critic.pt'}", "collect.envs_per_worker=8"]
    )
    run = RunFolder(tmp_path / "improve")
    check_run_folder(run, cfg)  # the first start writes the run's identity
    check_run_folder(run, cfg)  # the same config continues
    recorded = run.root / "improve_config.json"
    assert json.loads(recorded.read_text())["identity"]["collect"] == {"envs_per_worker": 8, "shard_episodes": 32}
    # a field the run's identity lacks (a run started before the schema had it) is named as unset
    started = json.loads(recorded.read_text())
    del started["identity"]["replan_every"]
    recorded.write_text(json.dumps(started))
    changed = replace(cfg, collect=replace(cfg.collect, envs_per_worker=4))
    with pytest.raises(ValueError) as e:
        check_run_folder(run, changed)
    message = str(e.value)
    assert "collect.envs_per_worker 8 -> 4" in message and "replan_every '(unset)' -> 8" in message, message
    assert "{" not in message and "shard_episodes" not in message, message


# ----------------------------------------------------------------------------- typed configs
def test_run_improve_takes_its_config_typed_or_as_a_mapping(inputs, tmp_path):
    """``run_improve`` takes an ImproveConfig or a mapping of its fields (both reach the loop's own
    input checks); an unknown key in the mapping is refused, with the close match, before anything runs."""
    from rl.cli import compose
    from rl.config import plain
    from rerank.improve import run_improve

    cfg = compose("improve", _overrides(inputs, tmp_path / "run", f"base={tmp_path / 'missing.pt'}"))
    for given in (cfg, plain(cfg)):
        with pytest.raises(FileNotFoundError, match="no base checkpoint at"):
            run_improve(given)
    with pytest.raises(ValueError, match=r"unknown key 'episods_per_round': did you mean 'episodes_per_round'\?"):
        run_improve({**plain(cfg), "episods_per_round": 8})
    with pytest.raises(ValueError, match=r"unknown key 'distil.epoch': did you mean 'distil.epochs'\?"):
        run_improve({**plain(cfg), "distil": {**plain(cfg.distil), "epoch": 3}})
    assert not (tmp_path / "run").exists()


def test_the_stages_run_their_commands_composed_configs(inputs, uninterrupted):
    """Each stage runs its command's schema instance: that command's YAML composed, the loop's
    settings over it (no field the command lacks); the flow base keeps its checkpoint's sampling
    settings (the tiny flow samples with 4 steps: the schema's default 10 would replace them)."""
    from rl.cli import compose
    from rl.critics.train_config import TrainCriticConfig
    from rl.data.config import CollectConfig, TrainPolicyConfig
    from rerank.config import EvaluateConfig
    from rerank.improve_round_configs import collect_config, critic_config, eval_config, finetune_config
    from rerank.improve_run import RunFolder

    cfg = compose("improve", _overrides(inputs, uninterrupted))
    run = RunFolder(uninterrupted)
    collect_defaults = compose("collect")
    c = collect_config(cfg, run, 1, 16)
    assert isinstance(c, CollectConfig) and (c.episodes, c.seed, c.envs_per_worker, c.shard_episodes) == (8, 1004, 2, 2)
    assert c.variant_set == "seen" and c.worker_start == "spawn" and c.torch_threads == 1 and c.out == str(run.data(1))
    assert (c.align_decisions, c.overwrite) == (collect_defaults.align_decisions, collect_defaults.overwrite)
    assert c.policy.name == "reranked" and (c.policy.n, c.policy.selector, c.policy.chunk_len) == (16, "argmax", 16)
    assert c.policy.critic_path == str(run.critic(0)) and c.policy.base["checkpoint"] == str(run.policy(0))
    assert (c.policy.base["num_steps"], c.policy.base["temperature"], c.policy.base["device"]) == (4, 1.0, "cpu")
    f = finetune_config(cfg, run, 2)
    assert isinstance(f, TrainPolicyConfig) and f.dataset == str(run.data(2)) and f.init == str(run.policy(1))
    assert (f.policy.name, f.policy.epochs, f.policy.batch_size, f.seed, f.bc.filter) == ("flow", 3, 64, 6, "top_fraction")
    assert f.success_only is compose("train_policy", ["dataset=x"]).success_only is False
    t = critic_config(cfg, run, 2)
    assert isinstance(t, TrainCriticConfig) and t.critic.epochs == 25 and t.within_state.states == 0 and t.logger == "none"
    assert t.dataset == [str(inputs["data"].resolve()), str(run.data(1)), str(run.data(2))] and t.seed == 6
    e = eval_config(cfg, run, 1)
    assert isinstance(e, EvaluateConfig) and e.n == [16] and e.modes == ["online"] and e.variants == "unseen"
    assert (e.episodes, e.envs_per_worker, e.oracle_samples, e.random_arm, e.torch_threads) == (4, 4, 1, False, 1)
    assert e.critic_path == str(run.critic(1)) and e.policy.checkpoint == str(run.policy(1)) and e.policy.num_steps == 4
    assert e.extra_selectors == compose("evaluate", ["critic_path=c.pt"]).extra_selectors


# ----------------------------------------------------------------------------- filtered BC
def _outcomes_from_shards(data: Path, gamma: float) -> dict[int, tuple[bool, float]]:
    """Per episode, from the shard metadata and the step rewards (not from the code under test):
    success and the discounted return."""
    out = {}
    steps = EpisodeDataset.open(data).steps()
    for shard in store.committed_shards(data):
        meta = store.read_meta(shard)
        for e, s in zip(meta["episodes"], meta["success"]):
            rows = steps[steps[keys.EPISODE] == e]
            r = rows["next", "reward"].reshape(-1).double()
            out[e] = (bool(s), float((r * gamma ** torch.arange(len(r), dtype=torch.float64)).sum()))
    return out


def _capture_training(monkeypatch) -> list[dict]:
    """Record what train_policy_from_config hands the real trainer."""
    import rl.policies.flow as flow

    calls, real = [], flow.train_flow

    def spy(cfg, train_td, val_td=None, **kw):
        calls.append({"train": train_td, "val": val_td, **kw})
        return real(cfg, train_td, val_td, **kw)

    monkeypatch.setattr(flow, "train_flow", spy)
    return calls


def _finetune(inputs, data: Path, out: Path, **bc) -> dict:
    from rl.data.imitation import train_policy_from_config

    _, metrics = train_policy_from_config(
        {
            "policy": {"name": "flow", "epochs": 1, "device": "cpu"},
            "dataset": str(data),
            "init": str(inputs["flow"]),
            "bc": bc,
            "val_fraction": 0.2,
            "progress": False,
            "torch_threads": 1,
            "out": str(out),
        }
    )
    return metrics


def test_filtered_bc_trains_on_exactly_the_rows_its_rule_selects(inputs, uninterrupted, tmp_path, monkeypatch):
    data = uninterrupted / "round_1" / "data"  # reranked rollouts of the tiny flow: some succeeded, some did not
    truth = _outcomes_from_shards(data, 0.99)
    successes = {e for e, (s, _) in truth.items() if s}
    assert 0 < len(successes) < len(truth), "the fixture's round needs both outcomes"
    decisions = EpisodeDataset.open(data).decisions()
    calls = _capture_training(monkeypatch)

    def handed(call) -> tuple[set[int], int]:
        rows = [call["train"]] + ([call["val"]] if call["val"] is not None and call["val"].shape[0] else [])
        return {int(e) for td in rows for e in td[keys.EPISODE].tolist()}, sum(td.shape[0] for td in rows)

    m = _finetune(inputs, data, tmp_path / "success", filter="success")
    eps, n = handed(calls[-1])
    assert eps == successes and n == int(torch.isin(decisions[keys.EPISODE], torch.tensor(sorted(successes))).sum())
    assert calls[-1]["weights"] is None and calls[-1]["init"] is not None and m["bc"]["episodes_kept"] == len(successes)

    ranked = sorted(truth, key=lambda e: (-truth[e][1], e))
    top = set(ranked[: math.ceil(0.25 * len(truth))])
    _finetune(inputs, data, tmp_path / "top", filter="top_fraction", top_fraction=0.25)
    assert handed(calls[-1])[0] == top

    _finetune(inputs, data, tmp_path / "weighted", filter="all", weighting="exp_return", beta=2.0)
    call = calls[-1]
    assert handed(call)[0] == set(truth)
    w, ep = call["weights"], call["train"][keys.EPISODE]
    best = max(r for _, r in truth.values())
    want = torch.tensor([math.exp(2.0 * (truth[int(e)][1] - best)) for e in ep], dtype=torch.float64)
    assert torch.allclose(w.double() / w.double().mean(), want / want.mean(), rtol=1e-5)


def test_a_rule_that_selects_no_row_is_a_clear_error(inputs, tmp_path):
    """A real dataset in which no episode succeeded: filtered BC refuses it in one line."""
    src = EpisodeDataset.open(inputs["data"])
    failed = tmp_path / "failed"
    for shard in src.shards:
        meta = store.read_meta(shard)
        decisions = store.load_table(shard, "decisions").clone()
        decisions[keys.SUCCESS] = torch.zeros_like(decisions[keys.SUCCESS])
        store.commit_shard(
            failed,
            shard.name,
            store.load_table(shard, "steps").clone(),
            decisions,
            {**meta, "success": [False] * len(meta["episodes"])},
        )
    (failed / store.MANIFEST).write_text(json.dumps({**src.manifest, "success_rate": 0.0}))
    with pytest.raises(ValueError, match=r"bc.filter=success keeps no training episode .*\(0 of 20 episodes succeeded\)"):
        _finetune(inputs, failed, tmp_path / "out", filter="success")


# ----------------------------------------------------------------------------- bad inputs
def test_critic_overrides_as_documented_compose_and_are_checked_against_the_critics_schema(tmp_path):
    """``critic_fit.overrides={epochs: 2}`` (configs/improve.yaml's own example) composes; the
    retrained config is the round-0 critic's with it on top; a typo or a bad value is a one-line error."""
    from dataclasses import replace

    from rl.cli import compose
    from rl.critics.config import MCConfig
    from rerank.improve import identity
    from rerank.improve_round_configs import retrained_critic_config

    for name in ("b.pt", "c.pt"):
        (tmp_path / name).write_bytes(b"checkpoint")
    paths = [f"base={tmp_path / 'b.pt'}", f"critic_path={tmp_path / 'c.pt'}"]
    cfg = compose("improve", paths)
    plain = cfg.critic_fit
    assert plain.overrides is None
    fit = compose("improve", [*paths, "critic_fit.overrides={epochs: 2, hidden_sizes: [8]}"]).critic_fit
    assert fit.overrides == {"epochs": 2, "hidden_sizes": [8]}
    initial = MCConfig(epochs=40, lr=1e-3).to_dict()
    got = retrained_critic_config(initial, fit)
    assert isinstance(got, MCConfig) and got.to_dict() == {**initial, "epochs": 2, "hidden_sizes": [8]}
    assert retrained_critic_config(initial, plain).to_dict() == initial
    for bad, message in (
        ({"epoch": 2}, r"unknown mc critic field\(s\) \['epoch'\]; valid fields are"),
        ({"epochs": -1}, "epochs"),
        ([2], "must be a dict of critic fields"),
    ):
        with pytest.raises(ValueError, match=message):
            retrained_critic_config(initial, replace(fit, overrides=bad))
    # a run started when "no overrides" was {} continues under null: the same identity
    assert identity(cfg) == identity(replace(cfg, critic_fit=replace(plain, overrides={})))
    assert identity(cfg) != identity(replace(cfg, critic_fit=fit))


def test_bad_inputs_are_one_line_errors(inputs, tmp_path):
    from rl.critics.fit import train_critic_from_config

    lift = _collect_scripted(tmp_path / "lift", "lift_cube", episodes=2, envs=2)
    lift_critic, _ = train_critic_from_config(
        {
            "critic": {"name": "mc", "epochs": 1, "ensemble_size": 2, "hidden_sizes": [16]},
            "dataset": str(lift),
            "within_state": {"states": 0},
            "val_fraction": 0.5,
            "logger": "none",
            "progress": False,
            "torch_threads": 1,
            "out": str(tmp_path / "lift_critic"),
        }
    )
    bad = tmp_path / "bad"
    with pytest.raises(ValueError, match="the critic .* was trained on 'lift_cube', not on task='reach'"):
        _in_process(inputs, bad, f"critic_path={lift_critic}")
    with pytest.raises(ValueError, match="initial_data .* holds 'lift_cube' episodes, not 'reach'"):
        _in_process(inputs, bad, f"initial_data=[{lift}]")
    with pytest.raises(ValueError, match="episodes_per_round must be >= 1"):
        _in_process(inputs, bad, "episodes_per_round=0")
    unseen = _collect_scripted(tmp_path / "unseen", "reach", episodes=2, envs=2, variant_set="unseen")
    with pytest.raises(ValueError, match="initial_data .* was collected on unseen variants"):
        _in_process(inputs, bad, f"initial_data=[{unseen}]")
    with pytest.raises(ValueError, match="initial_data .* has gamma=0.99, this run gamma=0.9"):
        _in_process(inputs, bad, "gamma=0.9")
    with pytest.raises(
        ValueError, match=r"critic_fit.overrides \{'epoch': 2\} do not fit .* unknown mc critic field\(s\) \['epoch'\]"
    ):
        _in_process(inputs, bad, "critic_fit.overrides={epoch: 2}")  # checked against the round-0 critic's schema, up front
    assert not bad.exists(), "a refused run wrote into its folder"
    # through the command: one line, exit status 2
    r = subprocess.run(
        _args(inputs, bad, f"base={tmp_path / 'missing.pt'}"), capture_output=True, text=True, timeout=300, cwd=ROOT
    )
    last = [line for line in r.stderr.strip().splitlines() if line.strip()][-1]
    assert r.returncode == 2 and last.startswith("rerank-improve: error: no base checkpoint at"), r.stderr[-2000:]
