"""The report of a ``rerank-improve`` run: ``improve_report.json``, ``improve_report.md`` and
``success_vs_round.png``, from the run folder's stage files and evaluation logs alone (so it can be
rewritten at any time, also for a run still going).

``improve_report.json``::

    {"task", "n", "eval_episodes", "run",
     "rounds": [{"round", "base_success", "reranked_success", "base_ci": [lo, hi], "reranked_ci": [lo, hi],
                 "mcnemar_p_vs_round0", "episodes",
                 "base_mcnemar_p_vs_round0", "base_vs_round0_reranked_p", "base_vs_round0_reranked_difference",
                 "reranked_difference_vs_round0", "reranked_vs_base_p", "paired_with_round0",
                 "collected_episodes", "collected_success", "distilled_episodes", "base_spread", "seconds": {...}}, ...],
     "timing": {"round_seconds", "mean_round_seconds", "shares": {"collection", "training", "evaluation"}}}

``episodes`` is the number of paired evaluation episodes behind a round's figures;
``mcnemar_p_vs_round0`` is McNemar's test of that round's reranked-of-N against round 0's
reranked-of-N on the same starts (``base_mcnemar_p_vs_round0``: the bases; ``base_vs_round0_reranked_p``:
this round's base against round 0's reranked-of-N, the target of distillation). Pairs are matched
by episode id and counted only where both start digests agree; a round whose starts differ from
round 0's gets ``paired_with_round0: false`` and ``null`` p-values. ``base_spread``: how diverse
the round's base still is (:func:`base_spread`). Rates are fractions; missing numbers are ``null``.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rerank import metrics as M
from rerank.improve_config import ImproveConfig
from rerank.report_tables import fmt_p
from rl.config import typed
from rl.data import store
from rl.outputs import json_safe


def _episode_rows(eval_dir: Path) -> dict[str, dict[int, dict]]:
    """Finished evaluation episodes by job key, then episode id."""
    out: dict[str, dict[int, dict]] = {}
    path = eval_dir / "episodes.jsonl"
    if not path.exists():
        return out
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        out.setdefault(row["key"], {})[int(row["episode"])] = row
    return out


def paired_mcnemar(a: dict[int, dict], b: dict[int, dict]) -> tuple[float | None, bool, int]:
    """McNemar's p of ``a`` against ``b`` over the episodes both finished, with whether every one
    of them started from the same state in both (by digest) and how many there are; ``None`` when
    unpaired or empty."""
    common = sorted(set(a) & set(b))
    paired = all(a[e].get("start_digest") == b[e].get("start_digest") for e in common)
    if not common or not paired:
        return None, paired, len(common)
    res = M.mcnemar([bool(a[e]["success"]) for e in common], [bool(b[e]["success"]) for e in common])
    return float(res["p_value"]), True, len(common)


def _rate(rows: dict[int, dict]) -> tuple[float | None, list]:
    if not rows:
        return None, [None, None]
    k = sum(bool(r["success"]) for r in rows.values())
    lo, hi = M.wilson_interval(k, len(rows))
    return k / len(rows), [lo, hi]


SPREAD_SAMPLES = 16


def base_spread(run: Path, k: int) -> float | None:
    """How diverse round ``k``'s base still is: the mean pairwise distance (metres, the six position
    coordinates of the whole chunk, :func:`~rl.policies.flow.mean_pairwise_distance`) of
    :data:`SPREAD_SAMPLES` chunks it samples at each of round 0's evaluation start states, averaged
    over the states (the same states and noise seeds every round). Distillation sharpens the base
    towards the chunks the critic picks; a spread falling towards zero means the next rounds'
    reranking has little left to choose from. Cached in ``round_k/eval/base_spread.json``."""
    cache = run / f"round_{k}" / "eval" / "base_spread.json"
    if cache.exists():
        return json.loads(cache.read_text())["base_spread"]
    shards = store.committed_shards(run / "round_0" / "eval" / "base_decisions")
    policy_path = run / f"round_{k}" / "policy" / "policy.pt"
    if not shards or not policy_path.exists():
        return None
    import torch

    from rl import keys
    from rl.policies.flow import FlowChunkPolicy, mean_pairwise_distance
    from rl.policies.noise import with_row_seeds

    decisions = store.cat_tables([store.load_table(sh, "decisions") for sh in shards])
    first = decisions[decisions[keys.DECISION_T] == 0]
    first = first[torch.argsort(first[keys.EPISODE])].select(keys.OBS)
    policy = FlowChunkPolicy.load(policy_path)
    chunks = policy.sample(with_row_seeds(first, list(range(first.shape[0]))), SPREAD_SAMPLES)
    spread = float(np.mean([mean_pairwise_distance(c) for c in chunks]))
    store.write_json_atomic(cache, {"base_spread": spread, "states": int(first.shape[0]), "samples": SPREAD_SAMPLES})
    return spread


def _marker(run: Path, k: int, stage: str) -> dict | None:
    path = run / f"round_{k}" / f"{stage}.json"
    return json.loads(path.read_text()) if path.exists() else None


def summarise(run: Path, cfg: ImproveConfig) -> dict:
    """The report dict of the rounds whose evaluation is done."""
    n = int(cfg.n)
    base_key, rer_key = "base#0", f"reranked@{n}"
    rounds, zero = [], None
    k = 0
    while (run / f"round_{k}" / "eval.json").exists():
        jobs = _episode_rows(run / f"round_{k}" / "eval")
        base, rer = jobs.get(base_key, {}), jobs.get(rer_key, {})
        if zero is None:
            zero = (base, rer)
        base_rate, base_ci = _rate(base)
        rer_rate, rer_ci = _rate(rer)
        row: dict[str, Any] = {
            "round": k,
            "base_success": base_rate,
            "reranked_success": rer_rate,
            "base_ci": base_ci,
            "reranked_ci": rer_ci,
            "mcnemar_p_vs_round0": None,
            "episodes": len(base),
        }
        p_in, _, _ = paired_mcnemar(rer, base)
        row["reranked_vs_base_p"] = p_in
        row["base_vs_round0_reranked_p"], paired_target, _ = paired_mcnemar(base, zero[1])
        row["base_vs_round0_reranked_difference"] = None if base_rate is None or not zero[1] else base_rate - _rate(zero[1])[0]
        if k > 0:
            row["mcnemar_p_vs_round0"], paired_r, _ = paired_mcnemar(rer, zero[1])
            row["base_mcnemar_p_vs_round0"], paired_b, _ = paired_mcnemar(base, zero[0])
            row["reranked_difference_vs_round0"] = None if rer_rate is None or not zero[1] else rer_rate - _rate(zero[1])[0]
            row["paired_with_round0"] = bool(paired_r and paired_b and paired_target)
        else:
            row.update(base_mcnemar_p_vs_round0=None, reranked_difference_vs_round0=0.0, paired_with_round0=True)
        collect, finetune = _marker(run, k, "collect"), _marker(run, k, "finetune")
        row["collected_episodes"] = collect["episodes"] if collect else None
        row["collected_success"] = collect["success_rate"] if collect else None
        # the episodes trained on: kept by the BC rule, less the held-out ones (older runs: all kept)
        row["distilled_episodes"] = finetune["bc"].get("episodes_trained", finetune["bc"]["episodes_kept"]) if finetune else None
        row["base_spread"] = base_spread(run, k)
        seconds = {s: (m["seconds"] if (m := _marker(run, k, s)) else None) for s in ("collect", "finetune", "critic", "eval")}
        seconds["total"] = sum(v for v in seconds.values() if v is not None)
        row["seconds"] = seconds
        rounds.append(row)
        k += 1
    return {
        "task": cfg.task.name,
        "n": n,
        "eval_episodes": int(cfg.eval.episodes),
        "run": str(run),
        "rounds": rounds,
        "timing": timing(rounds),
    }


def timing(rounds: Sequence[dict]) -> dict:
    """Wall time of the improvement rounds (1..K) and the shares of collection, training
    (fine-tuning and the critic) and evaluation in it."""
    later = [r["seconds"] for r in rounds if r["round"] > 0]
    if not later:
        return {
            "round_seconds": [],
            "mean_round_seconds": None,
            "shares": {"collection": None, "training": None, "evaluation": None},
        }
    total = sum(s["total"] for s in later)
    part = lambda *names: sum((s[x] or 0.0) for s in later for x in names)  # noqa: E731
    return {
        "round_seconds": [s["total"] for s in later],
        "mean_round_seconds": total / len(later),
        "shares": {
            "collection": part("collect") / total,
            "training": part("finetune", "critic") / total,
            "evaluation": part("eval") / total,
        }
        if total > 0
        else {"collection": None, "training": None, "evaluation": None},
    }


# ----------------------------------------------------------------------------- markdown and plot
def _pct(x) -> str:
    return "n/a" if x is None else f"{100 * x:.1f}%"


def _ci(ci) -> str:
    return "" if not ci or ci[0] is None else f" [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]"


def _s(x) -> str:
    return "n/a" if x is None else f"{x:.0f}"


def plot_success_vs_round(report: dict, path: Path) -> Path | None:
    """Success against round for base and reranked-of-N, 95% Wilson intervals as error bars."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator, PercentFormatter

    rounds = [r for r in report["rounds"] if r["base_success"] is not None]
    if not rounds:
        return None
    fig = Figure(figsize=(6.4, 4.4), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for key, label, style, shift in (
        ("base", "base (N=1)", {"color": "0.35", "marker": "s"}, -0.04),
        ("reranked", f"reranked-of-{report['n']}", {"color": "tab:blue", "marker": "o"}, 0.04),
    ):
        pts = [r for r in rounds if r[f"{key}_success"] is not None]
        x = np.array([r["round"] for r in pts], float) + shift
        y = np.array([r[f"{key}_success"] for r in pts])
        lo = np.array([r[f"{key}_ci"][0] for r in pts])
        hi = np.array([r[f"{key}_ci"][1] for r in pts])
        ax.errorbar(x, y, yerr=np.vstack([y - lo, hi - y]), label=label, capsize=4, lw=1.8, ms=6, **style)
    if rounds[0]["reranked_success"] is not None:
        ax.axhline(rounds[0]["reranked_success"], color="tab:blue", ls=":", lw=1, label="round 0 reranked")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.yaxis.set_major_formatter(PercentFormatter(1.0))
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("round")
    ax.set_ylabel("success on unseen variants (95% Wilson CI)")
    ax.set_title(f"{report['task']}: success vs round ({report['eval_episodes']} paired episodes per arm)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="lower right", fontsize="small")
    fig.tight_layout()
    fig.savefig(path)
    return path


def markdown(report: dict, plot: Path | None, cfg: ImproveConfig) -> str:
    n = report["n"]
    d = cfg.distil
    lines = [
        f"# Self-improvement: {report['task']}",
        "",
        f"Base and reranked-of-{n} on {report['eval_episodes']} unseen-variant starts, the same starts every round "
        f"(paired with round 0 by episode id and start digest). Each round collects {cfg.episodes_per_round} "
        f"reranked episodes on seen variants, fine-tunes the base on "
        f"{'that round' if d.data == 'round' else 'every round so far'}'s data (filter `{d.filter}`, "
        f"weighting `{d.weighting}`, {d.epochs} epochs at lr {d.lr}) and retrains the critic on all rollouts so far.",
        "",
    ]
    if plot is not None:
        lines += [f"![success vs round]({plot.name})", ""]
    header = [
        "round",
        "base (N=1)",
        f"reranked-of-{n}",
        "McNemar p reranked vs round 0",
        "p base vs round 0 base",
        f"p base vs round-0 reranked-of-{n}",
        "collected (success)",
        "distilled episodes",
        "base spread (m)",
    ]
    lines += ["| " + " | ".join(header) + " |", "| " + " | ".join([":---"] + ["---:"] * (len(header) - 1)) + " |"]
    for r in report["rounds"]:
        coll = "n/a" if r["collected_episodes"] is None else f"{r['collected_episodes']} ({_pct(r['collected_success'])})"
        lines.append(
            "| "
            + " | ".join(
                [
                    str(r["round"]),
                    _pct(r["base_success"]) + _ci(r["base_ci"]),
                    _pct(r["reranked_success"]) + _ci(r["reranked_ci"]),
                    fmt_p(r["mcnemar_p_vs_round0"]),
                    fmt_p(r.get("base_mcnemar_p_vs_round0")),
                    fmt_p(r.get("base_vs_round0_reranked_p")),
                    coll,
                    "n/a" if r["distilled_episodes"] is None else str(r["distilled_episodes"]),
                    "n/a" if r.get("base_spread") is None else f"{r['base_spread']:.3f}",
                ]
            )
            + " |"
        )
    lines += [
        "",
        f"Base spread: mean pairwise distance of {SPREAD_SAMPLES} chunks the round's base samples at each of round 0's "
        "evaluation start states (both tools' positions over the whole chunk, flattened); falling towards 0 means reranking has less left to choose from.",
    ]
    unpaired = [r["round"] for r in report["rounds"] if not r.get("paired_with_round0", True)]
    if unpaired:
        lines += [
            "",
            f"**Rounds {unpaired} did not start from round 0's states: their comparisons with round 0 are not paired.**",
        ]
    lines += [
        "",
        "## Wall time per round (s)",
        "",
        "| round | collect | fine-tune | critic | eval | total |",
        "| :--- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in report["rounds"]:
        s = r["seconds"]
        lines.append(
            f"| {r['round']} | {_s(s['collect'])} | {_s(s['finetune'])} | {_s(s['critic'])} | {_s(s['eval'])} | {_s(s['total'])} |"
        )
    t = report["timing"]
    if t["mean_round_seconds"] is not None:
        sh = t["shares"]
        lines += [
            "",
            f"Rounds 1-{len(t['round_seconds'])}: {t['mean_round_seconds']:.0f} s per round on average; "
            f"collection {_pct(sh['collection'])}, training (fine-tune + critic) {_pct(sh['training'])}, "
            f"evaluation {_pct(sh['evaluation'])}. Seconds are those of the attempt that finished each stage.",
        ]
    return "\n".join(lines) + "\n"


def write_improve_report(run: Path, cfg: ImproveConfig | Mapping[str, Any]) -> dict:
    """Write ``improve_report.json``, ``improve_report.md`` and the plot into ``run`` (``cfg``: the
    run's :class:`~rerank.config.ImproveConfig`, or a mapping of its fields); returns the report."""
    cfg = typed(ImproveConfig, cfg)
    run = Path(run)
    report = json_safe(summarise(run, cfg))
    plot = plot_success_vs_round(report, run / "success_vs_round.png")
    store.write_json_atomic(run / "improve_report.json", report)
    (run / "improve_report.md").write_text(markdown(report, plot, cfg))
    return report
