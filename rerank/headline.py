"""The report's headline: what the evaluation found, in figures and in one sentence.

From the report dict's online section (:mod:`rerank.report`) only: the base arm, the best
reranked arm (the highest success rate, or mean return on a task without a success signal), the
oracle at that N and the headroom captured, the paired test of that arm against the base (McNemar
on success, the paired t-test on returns where there is no success signal), and a verdict computed
from those numbers and from ``report["warnings"]`` (:func:`verdict`). report.md and report.html
show the same cells (:func:`headline_cells`) and the same sentence.

An arm "differs significantly" from the base when its paired p-value is below :data:`ALPHA`
(uncorrected for the number of arms compared; every comparison is in the tables below the headline).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from rerank.report_tables import fmt, fmt_p, is_missing, pct, per_n, sorted_arms

__all__ = ["ALPHA", "Cell", "Headline", "Verdict", "headline", "headline_cells", "verdict"]

ALPHA = 0.05
#: what rerank-eval's line about a critic gated off as untrusted says (rerank.eval_branched.gated_line)
GATE_MARK = "executes the base's own draw"

Level = Literal["gain", "none", "warning", "loss"]
_SEVERITY = {"gain": 0, "none": 1, "warning": 2, "loss": 3}


@dataclass(frozen=True)
class Verdict:
    """The sentence, and how it reads: ``gain`` (an arm is significantly better, nothing to warn of),
    ``none`` (no arm differs), ``warning`` (something undermines the comparison), ``loss`` (an arm is
    significantly worse than the base)."""

    text: str
    level: Level


@dataclass(frozen=True)
class Headline:
    """The figures the headline shows: rows of ``online.arms`` and ``online.vs_base``, as they are."""

    has_success: bool
    base: Mapping[str, Any]
    best: Mapping[str, Any] | None  # the best reranked arm's row of online.arms
    best_vs_base: Mapping[str, Any] | None  # its row of online.vs_base
    oracle: Mapping[str, Any] | None  # the oracle at the best arm's N, where measured
    headroom: float | None  # headroom captured at that N (the plain reranked arm only)
    verdict: Verdict


@dataclass(frozen=True)
class Cell:
    """One figure of the headline: ``key`` (stable, for pages and tests), its label, the shown
    value and detail, and the raw number shown (``None`` where there is none)."""

    key: str
    label: str
    value: str
    detail: str
    raw: float | None


# --------------------------------------------------------------------------------------------
# picking the rows
# --------------------------------------------------------------------------------------------


def _has_success(online: Mapping[str, Any]) -> bool:
    return bool(online.get("has_success", True))


def arm_name(arm: str, n: int) -> str:
    """``reranked``, 16 -> ``reranked-of-16``; an N = 1 arm by its name alone (as the per-episode table)."""
    return f"{arm}-of-{int(n)}" if int(n) > 1 else str(arm)


def _is_reranked(arm: str) -> bool:
    # reranked, reranked/<selector>, reranked[<critic>]..., reranked+mode: all pick among N candidates with a critic
    return str(arm).startswith("reranked")


def _value(row: Mapping[str, Any], has_success: bool) -> float | None:
    """The headline metric of an arm row: its success rate, or its mean return without a success signal."""
    v = row.get("success_rate" if has_success else "mean_return")
    return None if is_missing(v) else float(v)


def _comparison(row: Mapping[str, Any], has_success: bool) -> tuple[float | None, float | None]:
    """(difference to base, paired p-value) of a vs_base row, on success or on return."""
    diff = row.get("success_difference" if has_success else "return_difference")
    p = row.get("mcnemar_p" if has_success else "return_diff_p")
    return (None if is_missing(diff) else float(diff)), (None if is_missing(p) else float(p))


def _direction(row: Mapping[str, Any], has_success: bool, alpha: float) -> int:
    """+1 significantly better than the base, -1 significantly worse, 0 neither (or not measured)."""
    diff, p = _comparison(row, has_success)
    if diff is None or p is None or p >= alpha or diff == 0:
        return 0
    return 1 if diff > 0 else -1


def _test_name(row: Mapping[str, Any] | None, has_success: bool, method: bool = False) -> str:
    """``McNemar`` (with ``method``: ``McNemar (exact)``), or ``t-test`` without a success signal."""
    if not has_success:
        return "t-test"
    how = row.get("mcnemar_test") if row else None
    return "McNemar" + (f" {how}" if method and how not in (None, "none") else "")


def _vs_base(online: Mapping[str, Any]) -> dict[tuple[str, int], Mapping[str, Any]]:
    rows = online.get("vs_base") or []
    for i, r in enumerate(rows):
        if not isinstance(r, Mapping) or "arm" not in r or "n" not in r:
            raise ValueError(f"online['vs_base'][{i}] must be a dict with at least 'arm' and 'n', got {r!r}")
    return {(str(r["arm"]), int(r["n"])): r for r in rows}


def _rank_key(row: Mapping[str, Any], cmp: Mapping[str, Any] | None, has_success: bool) -> tuple[float, float, int]:
    """Best first when sorted descending: the higher metric, then the smaller p-value, then the smaller N."""
    p = _comparison(cmp, has_success)[1] if cmp else None
    return (_value(row, has_success), -(p if p is not None else 1.0), -int(row["n"]))


def _best(
    rows: Sequence[Mapping[str, Any]], vs: Mapping[tuple[str, int], Mapping[str, Any]], has_success: bool
) -> Mapping[str, Any] | None:
    ranked = [r for r in rows if _value(r, has_success) is not None]
    if not ranked:
        return None
    return max(ranked, key=lambda r: _rank_key(r, vs.get((str(r["arm"]), int(r["n"]))), has_success))


# --------------------------------------------------------------------------------------------
# the sentence
# --------------------------------------------------------------------------------------------


def _shown(v: float | None, has_success: bool) -> str:
    if v is None:
        return "n/a"
    return f"{pct(v)}%" if has_success else fmt(v, 2)


def _subject(arm: str, n: int, first: bool = True) -> str:
    """The arm as a sentence's subject: ``Reranking of 16`` (``reranking of 16`` after a ``Warning:``)."""
    if arm != "reranked":
        return arm_name(arm, n)
    return f"{'R' if first else 'r'}eranking of {int(n)}"


def _change(
    row: Mapping[str, Any], cmp: Mapping[str, Any], base: Mapping[str, Any], has_success: bool, verb: str, first: bool = True
) -> str:
    """``Reranking of 16 raised success from 43.0% to 90.0% (paired McNemar p = 1.1e-09)``."""
    metric = "success" if has_success else "the mean return"
    _, p = _comparison(cmp, has_success)
    return (
        f"{_subject(str(row['arm']), int(row['n']), first)} {verb} {metric} from {_shown(_value(base, has_success), has_success)} "
        f"to {_shown(_value(row, has_success), has_success)} (paired {_test_name(cmp, has_success)} p = {fmt_p(p)})"
    )


def _standing(row: Mapping[str, Any], cmp: Mapping[str, Any], base: Mapping[str, Any], has_success: bool) -> str:
    """``reranked-of-16 at 47.0% against 45.0%, paired McNemar p = 0.61``."""
    _, p = _comparison(cmp, has_success)
    return (
        f"{arm_name(str(row['arm']), int(row['n']))} at {_shown(_value(row, has_success), has_success)} against "
        f"{_shown(_value(base, has_success), has_success)}, paired {_test_name(cmp, has_success)} p = {fmt_p(p)}"
    )


def _gated(report: Mapping[str, Any], reranked: Sequence[Mapping[str, Any]]) -> str | None:
    """The warning when a critic was gated off as untrusted: named in ``report["gated_critics"]``
    (a report from before that field: said by rerank-eval's warning line), or shown by the numbers
    (every reranked arm executed the base's own draw at every decision). Where only extra critics
    were gated, the warning names them and leaves the main critic's arms out of it."""
    names = report.get("gated_critics")
    if names is None:  # an older report: the warning line says it, of the critic
        names, main_gated = [], any(GATE_MARK in str(w) for w in report.get("warnings") or [])
    else:
        main_gated = report.get("main_critic") in names
    fractions = [r.get("chose_base_fraction") for r in reranked]
    always_base = bool(fractions) and all(not is_missing(f) and float(f) >= 1.0 for f in fractions)
    selectors = _selector_names(report)
    if main_gated and selectors and "safe" not in selectors:  # the gate acts in the safe selector only
        return None
    if main_gated and selectors and selectors[0] != "safe":  # the main arms are another selector's: only the safe ones fell back
        return (
            "Warning: the critic was gated off as untrusted (its ranking at one state was no better than random): "
            "its safe arms executed the base's own draw."
        )
    if main_gated:
        how = " at every decision" if always_base else ""
        return (
            "Warning: the critic was gated off as untrusted (its ranking at one state was no better than random): "
            f"the reranked arms executed the base's own draw{how}."
        )
    if names:
        listed = ", ".join(str(n) for n in names)
        return (
            f"Warning: {'critic' if len(names) == 1 else 'critics'} {listed} {'was' if len(names) == 1 else 'were'} "
            "gated off as untrusted (ranking at one state no better than random): "
            f"{'its' if len(names) == 1 else 'their'} safe arms executed the base's own draw."
        )
    if always_base:  # no gate, but the numbers show the same: the safe selector never trusted the critic's pick
        return (
            "Warning: every reranked arm executed the base's own draw at every decision (the critic gated off as "
            "untrusted, or never confident enough for the safe selector): reranking changed nothing."
        )
    return None


def _selector_names(report: Mapping[str, Any]) -> list[str]:
    """The report's selectors by name, the main arms' first (``[]`` for a report that records none)."""
    cfg = report.get("config") or {}
    if "selector" not in cfg:
        return []
    chosen = [cfg["selector"], *(cfg.get("extra_selectors") or [])]
    return [str(x["name"]) if isinstance(x, Mapping) else str(x) for x in chosen]


def _others(report: Mapping[str, Any]) -> str | None:
    rest = [w for w in report.get("warnings") or [] if GATE_MARK not in str(w)]
    if not rest:
        return None
    return f"Warning: read the {'warning' if len(rest) == 1 else f'{len(rest)} warnings'} below the headline."


def verdict(report: Mapping[str, Any], alpha: float = ALPHA) -> Verdict:
    """The verdict of ``report`` in words, from its numbers: the best significant gain over the base
    (a reranked arm's where there is one) with the headroom it captured, or that no arm differs;
    then a warning for every arm significantly worse than the base, for a critic gated off as
    untrusted, for unpaired starts, and for the report's other warnings. Without an online base
    arm there is nothing to compare: a ``none`` verdict that says so."""
    online = report.get("online") or {}
    if not isinstance(online, Mapping):
        raise ValueError(f"report['online'] must be a dict, got {type(online).__name__}")
    has_success = _has_success(online)
    rows = sorted_arms(online)
    base = next((r for r in rows if r["arm"] == "base"), None)
    if base is None or _value(base, has_success) is None:
        return Verdict("No online base arm was measured: nothing to compare.", "none")
    vs = _vs_base(online)
    compared = [r for r in rows if (str(r["arm"]), int(r["n"])) in vs and _value(r, has_success) is not None]
    cmp = lambda r: vs[(str(r["arm"]), int(r["n"]))]  # noqa: E731
    gains = [r for r in compared if _direction(cmp(r), has_success, alpha) > 0]
    losses = [r for r in compared if _direction(cmp(r), has_success, alpha) < 0]
    reranked = [r for r in compared if _is_reranked(str(r["arm"]))]

    sentences: list[tuple[str, Level]] = []
    gate = _gated(report, reranked)
    if gate:
        sentences.append((gate, "warning"))
    reranked_gains = [r for r in gains if _is_reranked(str(r["arm"]))]
    if gains:
        top = _best(reranked_gains or gains, vs, has_success)
        text = _change(top, cmp(top), base, has_success, "raised")
        head = per_n(online, "headroom_captured").get(int(top["n"])) if top["arm"] == "reranked" else None
        if not is_missing(head):
            text += f", capturing {100 * float(head):.0f}% of the oracle's headroom"
        prefix = "" if reranked_gains or not reranked else "No reranked arm beats the base significantly; "
        sentences.append((prefix + text + ".", "gain"))
    elif not losses:
        best = _best(reranked or compared, vs, has_success)
        detail = f" (best: {_standing(best, cmp(best), base, has_success)})" if best is not None else ""
        sentences.append(("No arm differs significantly from the base" + detail + ".", "none"))
    for r in sorted(losses, key=lambda r: _comparison(cmp(r), has_success)[1]):
        sentences.append(
            (
                f"Warning: {_change(r, cmp(r), base, has_success, 'lowered', first=False)}: significantly worse than the base.",
                "loss",
            )
        )
    pairing = online.get("pairing") or {}
    if pairing and not pairing.get("paired", True):
        sentences.append(("Warning: start states differ between arms in some episodes: the comparison is not paired.", "warning"))
    other = _others(report)
    if other:
        sentences.append((other, "warning"))
    level = max((lvl for _, lvl in sentences), key=_SEVERITY.__getitem__)
    return Verdict(" ".join(s for s, _ in sentences), level)


# --------------------------------------------------------------------------------------------
# the figures
# --------------------------------------------------------------------------------------------


def headline(report: Mapping[str, Any], alpha: float = ALPHA) -> Headline | None:
    """The headline of ``report``, or ``None`` when it has no online base arm."""
    online = report.get("online") or {}
    if not isinstance(online, Mapping) or not online.get("arms"):
        return None
    has_success = _has_success(online)
    rows = sorted_arms(online)
    base = next((r for r in rows if r["arm"] == "base"), None)
    if base is None:
        return None
    vs = _vs_base(online)
    reranked = [r for r in rows if _is_reranked(str(r["arm"]))]
    best = _best(reranked, vs, has_success)
    oracle = headroom = None
    if best is not None:
        oracle = next((r for r in rows if r["arm"] == "oracle" and int(r["n"]) == int(best["n"])), None)
        if best["arm"] == "reranked":
            h = per_n(online, "headroom_captured").get(int(best["n"]))
            headroom = None if is_missing(h) else float(h)
    best_vs = vs.get((str(best["arm"]), int(best["n"]))) if best is not None else None
    return Headline(has_success, base, best, best_vs, oracle, headroom, verdict(report, alpha))


def _interval(row: Mapping[str, Any], has_success: bool) -> str:
    lo, hi = (row.get("ci_low"), row.get("ci_high")) if has_success else (row.get("return_ci_low"), row.get("return_ci_high"))
    if is_missing(lo) or is_missing(hi):
        return ""
    return f"95% CI [{pct(lo)}%, {pct(hi)}%]" if has_success else f"95% CI [{fmt(lo, 2)}, {fmt(hi, 2)}]"


def headline_cells(h: Headline) -> list[Cell]:
    """The headline's figures in order: base, best reranked arm, oracle (where measured), headroom
    captured (where measured), the paired p-value of the best arm against the base."""
    what = "success" if h.has_success else "mean return"
    cells = [
        Cell(
            "base",
            f"Base {what} (N=1)",
            _shown(_value(h.base, h.has_success), h.has_success),
            _interval(h.base, h.has_success),
            _value(h.base, h.has_success),
        )
    ]
    if h.best is None:
        return cells
    name = arm_name(str(h.best["arm"]), int(h.best["n"]))
    diff, p = _comparison(h.best_vs_base, h.has_success) if h.best_vs_base else (None, None)
    change = ""
    if diff is not None:
        change = f"{100 * diff:+.1f} points" if h.has_success else f"{diff:+.2f}"
    detail = ", ".join(x for x in (change, _interval(h.best, h.has_success)) if x)
    cells.append(
        Cell("best", f"Best: {name}", _shown(_value(h.best, h.has_success), h.has_success), detail, _value(h.best, h.has_success))
    )
    if h.oracle is not None:
        cells.append(
            Cell(
                "oracle",
                f"Oracle (best of {int(h.oracle['n'])})",
                _shown(_value(h.oracle, True), True),
                "pass@N over base replicates of each start",
                _value(h.oracle, True),
            )
        )
    if h.headroom is not None and math.isfinite(h.headroom):
        cells.append(
            Cell(
                "headroom",
                "Headroom captured",
                f"{100 * h.headroom:.0f}%",
                "of the oracle's gain over the base, same N",
                h.headroom,
            )
        )
    cells.append(
        Cell(
            "p",
            "Paired p, best vs base",
            fmt_p(p),
            _test_name(h.best_vs_base, h.has_success, method=True) + (" on success" if h.has_success else " on return"),
            p,
        )
    )
    return cells
