"""Write an evaluation report (markdown tables + PNG plots, and the same as one HTML page) from a report dict.

The report dict is produced by the evaluation driver; every section is optional and a missing
section (or a missing optional sub-key such as ``offline.scatter``) is skipped, both in
``report.md`` and in the plots::

    {"config": {...}, "hashes": {...}, "warnings": [str, ...],
     "gated_critics": [critic name, ...], "main_critic": str,
     "online": {"variants": str, "episodes": int,
                "arms": [{"arm": "base|random|reranked|oracle", "n": int, "success_rate": float,
                          "ci_low": float, "ci_high": float, "mean_return": float,
                          "episodes": int}, ...],
                "vs_base": [{"arm", "n", "return_difference", ..., "success_difference",
                             "mcnemar_p": float, "mcnemar_test": "exact" | "chi2_cc" | "none"}, ...],
                "headroom_captured": {"16": float, ...}, "mcnemar_p": {"16": float, ...},
                "pairing": {"paired": bool, ...}, "start_digests": {job key: [digest per episode], ...},
                "per_episode": [{"episode": int, "start_digest": str,
                                 "outcomes": {"base": {"success", "return", "steps"}, ...}}, ...]},
     "offline": {"mse", "r2", "spearman", "kendall", "auroc", "ece", "soft_opc": float,
                 "n_decisions": int,
                 "scatter": {"pred": [...], "observed": [...]},
                 "calibration": {"centres", "predicted", "observed", "counts": [...]}},
     "branched": {"within_state_spearman", "top1_agreement", "regret_ratio": float,
                  "states", "n", "rollouts": int, "common_noise": bool,
                  "example": {"pred": [...], "truth": [...]}},
     "videos": [{"episode": int, "start_digest": str, "same_start": bool,
                 "arms": [{"label", "success", "return", "steps"}, ...],
                 "mp4", "gif", "strip", "poster": paths relative to the report's folder}, ...]}

Both pages open with the headline (:mod:`rerank.headline`): the base, the best reranked arm, the
oracle and headroom captured, the paired p-value and a verdict in words computed from them.
Rates (``success_rate``, ``ci_low``, ``ci_high``) are fractions in [0, 1]; the report shows them
as percentages. ``nan`` / ``None`` values print as "n/a". The PNG plots are drawn by :mod:`rerank.report_plots`.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from rerank.headline import headline, headline_cells
from rerank.html_report import write_html
from rerank.report_plots import plot_calibration, plot_pred_vs_observed, plot_ranking_example, plot_success_vs_n
from rerank.report_tables import (
    ARM_ORDER,
    BRANCHED_NOTE,
    VS_BASE_NOTE,
    arms_table,
    branched_table,
    headroom_line,
    offline_table,
    online_meta,
    video_caption,
    vs_base_table,
)

__all__ = ["write_report", "report_pages", "ARM_ORDER", "REPORT_PAGES"]

#: the report's pages in the order a person is pointed to them: the page to open first
REPORT_PAGES = ("report.html", "report.md")


def _md_table(header: Sequence[str], rows: Sequence[Sequence[str]], align: str) -> list[str]:
    """Markdown table lines; ``align`` has one of 'l'/'r' per column."""
    sep = ["---:" if a == "r" else ":---" for a in align]
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join(sep) + " |"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return lines


# --------------------------------------------------------------------------------------------
# input checks
# --------------------------------------------------------------------------------------------


def _section(report: Mapping[str, Any], key: str) -> Mapping[str, Any] | None:
    sec = report.get(key)
    if sec is None:
        return None
    if not isinstance(sec, Mapping):
        raise ValueError(f"report[{key!r}] must be a dict, got {type(sec).__name__}")
    return sec


# --------------------------------------------------------------------------------------------
# markdown
# --------------------------------------------------------------------------------------------


def _online_md(online: Mapping[str, Any], plot: Path | None) -> list[str]:
    lines = ["## Online evaluation", ""]
    meta = online_meta(online)
    if meta:
        lines += [meta, ""]
    table = arms_table(online)
    if table:
        lines += _md_table(*table) + [""]
    table = vs_base_table(online)
    if table:
        lines += ["### Against base, paired by start", "", VS_BASE_NOTE, ""] + _md_table(*table) + [""]
    head = headroom_line(online)
    if head:
        lines += [head, ""]
    if plot is not None:
        lines += [f"![Success rate vs N]({plot.name})", ""]
    return lines


def _offline_md(offline: Mapping[str, Any], plots: Sequence[Path | None]) -> list[str]:
    lines = ["## Offline evaluation (held-out episodes)", ""]
    table = offline_table(offline)
    if table:
        lines += _md_table(*table) + [""]
    for p, title in zip(plots, ("Predicted vs observed", "Calibration")):
        if p is not None:
            lines += [f"![{title}]({p.name})", ""]
    return lines


def _branched_md(branched: Mapping[str, Any], plot: Path | None) -> list[str]:
    lines = ["## Offline evaluation (branched rollouts)", "", BRANCHED_NOTE, ""]
    table = branched_table(branched)
    if table:
        lines += _md_table(*table) + [""]
    if plot is not None:
        lines += [f"![Ranking example]({plot.name})", ""]
    return lines


def _videos_md(videos: Sequence[Mapping[str, Any]]) -> list[str]:
    lines = [
        "## Episode videos",
        "",
        "Base and reranked from the same start, replayed from their recorded commands; at each decision the "
        "reranked arm's N candidates are drawn coloured by the critic's score (red low, green high), the chosen "
        "one thicker. The MP4s (full size) are linked; report.html plays them.",
        "",
    ]
    for v in videos:
        lines += [f"**{video_caption(v)}** ([MP4]({v['mp4']}))", ""]
        if v.get("gif"):
            lines += [f"![{video_caption(v)}]({v['gif']})", ""]
    return lines


def _headline_md(report: Mapping[str, Any]) -> list[str]:
    """The verdict and the headline's figures (one table row), or nothing without an online base arm."""
    h = headline(report)
    if h is None:
        return []
    cells = headline_cells(h)
    row = [f"**{c.value}**" + (f" · {c.detail}" if c.detail else "") for c in cells]
    return [f"**Verdict:** {h.verdict.text}", ""] + _md_table([c.label for c in cells], [row], "r" * len(cells)) + [""]


def _provenance_md(report: Mapping[str, Any]) -> list[str]:
    lines: list[str] = []
    hashes = _section(report, "hashes")
    if hashes:
        lines += ["## Hashes", ""]
        lines += _md_table(["Item", "Hash"], [[str(k), f"`{v}`"] for k, v in hashes.items()], "ll")
        lines += [""]
    config = _section(report, "config")
    if config:
        lines += ["## Config", "", "```json", json.dumps(config, indent=2, sort_keys=True, default=str), "```", ""]
    return lines


# --------------------------------------------------------------------------------------------
# entry point
# --------------------------------------------------------------------------------------------


def report_pages(out_dir: Path) -> list[Path]:
    """The report pages written in ``out_dir``, ``report.html`` first (what a command's last lines name)."""
    return [Path(out_dir) / name for name in REPORT_PAGES if (Path(out_dir) / name).exists()]


def write_report(report: dict, out_dir: Path) -> list[Path]:
    """Write ``report.md``, the PNG plots and ``report.html`` for ``report`` into ``out_dir`` (created if needed).

    Returns the written paths, ``report.md`` first, then the plots in the order
    ``success_vs_n.png``, ``pred_vs_observed.png``, ``calibration.png``, ``ranking_example.png``,
    then ``report.html`` (:mod:`rerank.html_report`); a plot whose data is missing from the
    report is not written (and not linked). ``report["videos"]`` (episode videos, written by
    ``rerank-eval videos=K``) are linked from both pages.
    Raises ``ValueError`` if a present section is malformed.
    """
    if not isinstance(report, Mapping):
        raise ValueError(f"report must be a dict, got {type(report).__name__}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)

    online = _section(report, "online")
    offline = _section(report, "offline")
    branched = _section(report, "branched")

    p_success = plot_success_vs_n(online, out_dir / "success_vs_n.png") if online else None
    p_scatter = plot_pred_vs_observed(offline, out_dir / "pred_vs_observed.png") if offline else None
    p_calib = plot_calibration(offline, out_dir / "calibration.png") if offline else None
    p_rank = plot_ranking_example(branched, out_dir / "ranking_example.png") if branched else None

    lines = ["# chunk-rerank evaluation report", ""] + _headline_md(report)
    for warning in report.get("warnings") or []:  # a critic that does not rank at one state: said first
        lines += [f"> **{warning}**", ""]
    if online:
        lines += _online_md(online, p_success)
    if offline:
        lines += _offline_md(offline, (p_scatter, p_calib))
    if branched:
        lines += _branched_md(branched, p_rank)
    videos = report.get("videos") or []
    if videos:
        lines += _videos_md(videos)
    lines += _provenance_md(report)

    md = out_dir / "report.md"
    md.write_text("\n".join(lines).rstrip() + "\n", encoding="utf-8")
    plots = [p for p in (p_success, p_scatter, p_calib, p_rank) if p is not None]
    html = write_html(report, out_dir, plots)
    return [md] + plots + [html]
