"""The report's tables as cells: numbers formatted once, for report.md and report.html alike.

Each ``*_table`` function turns a section of the report dict (see :mod:`rerank.report`) into a
:data:`Table` (header, rows of strings, alignment), or ``None`` when the section has nothing to
show; the notes and sentences around them are here too, so the two renderings cannot drift.
Rates are fractions in [0, 1] shown as percentages; ``nan`` / ``None`` show as "n/a".
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

ARM_ORDER = ("base", "random", "reranked", "oracle")

OFFLINE_ROWS = (
    ("mse", "MSE (pred vs observed return)"),
    ("r2", "R²"),
    ("spearman", "Spearman ρ"),
    ("spearman_ceiling", "Spearman ρ of a perfect ordering (tie ceiling)"),
    ("kendall", "Kendall τ-b"),
    ("auroc", "Success AUROC"),
    ("ece", "ECE (expected calibration error)"),
    ("soft_opc", "SoftOPC"),
    ("n_decisions", "Decisions"),
)
BRANCHED_ROWS = (
    ("within_state_spearman", "Within-state Spearman ρ"),
    ("top1_agreement", "Top-1 agreement"),
    ("regret_ratio", "Regret ratio (critic / random pick)"),
    ("states", "States rolled out (M)"),
    ("informative_states", "Informative states (truth differs among candidates)"),
    ("constant_truth_states", "States with constant truth (counted, not scored)"),
    ("examined_states", "States examined to find M"),
    ("close_candidate_states", "Examined states whose candidates all stay within min_candidate_spread"),
    ("n", "Candidates per state (N)"),
    ("rollouts", "Rollouts per candidate (R)"),
    ("common_noise", "Candidates share continuation noise (common random numbers)"),
)


# --------------------------------------------------------------------------------------------
# number formatting
# --------------------------------------------------------------------------------------------


def is_missing(x: Any) -> bool:
    return x is None or (isinstance(x, float) and math.isnan(x))


def fmt(x: Any, decimals: int = 3) -> str:
    """A number for a table: ints as ints; floats fixed-point with ``decimals`` places, or in
    scientific notation (``decimals - 1`` places) when nonzero and below 1e-3 or from 1e5 up."""
    if is_missing(x):
        return "n/a"
    if isinstance(x, bool):
        return str(x)
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    if isinstance(x, (float, np.floating)):
        v = float(x)
        if math.isinf(v):
            return "∞" if v > 0 else "−∞"
        if v != 0.0 and (abs(v) >= 1e5 or abs(v) < 1e-3):
            return f"{v:.{max(1, decimals - 1)}e}"
        return f"{v:.{decimals}f}"
    return str(x)


def pct(x: Any, decimals: int = 1) -> str:
    """A fraction in [0, 1] as a percentage."""
    return "n/a" if is_missing(x) else f"{100.0 * float(x):.{decimals}f}"


def fmt_p(p: Any) -> str:
    """A p-value: three decimals, scientific below 0.001."""
    if is_missing(p):
        return "n/a"
    p = float(p)
    return f"{p:.1e}" if p < 1e-3 else f"{p:.3f}"


def sorted_arms(online: Mapping[str, Any]) -> list[Mapping[str, Any]]:
    arms = online.get("arms") or []
    for i, arm in enumerate(arms):
        if not isinstance(arm, Mapping) or "arm" not in arm or "n" not in arm:
            raise ValueError(f"online['arms'][{i}] must be a dict with at least 'arm' and 'n', got {arm!r}")
    rank = {name: i for i, name in enumerate(ARM_ORDER)}
    return sorted(arms, key=lambda a: (int(a["n"]), rank.get(a["arm"], len(rank)), a["arm"]))


def per_n(online: Mapping[str, Any], key: str) -> dict[int, Any]:
    d = online.get(key) or {}
    if not isinstance(d, Mapping):
        raise ValueError(f"online[{key!r}] must be a dict keyed by N, got {type(d).__name__}")
    try:
        return {int(k): v for k, v in d.items()}
    except (TypeError, ValueError):
        msg = f"online[{key!r}] keys must be N values like '16', got {list(d)}"
        raise ValueError(msg) from None


def online_meta(online: Mapping[str, Any]) -> str:
    """The sentence above the online tables: variants, episodes, pairing, interval kinds."""
    meta = []
    if online.get("variants") is not None:
        meta.append(f"Variants: **{online['variants']}**")
    if online.get("episodes") is not None:
        meta.append(f"episodes per arm: **{online['episodes']}**")
    has_success = online.get("has_success", True)
    pairing = online.get("pairing")
    if pairing:
        meta.append(
            "every arm and oracle replicate started episode e from the same simulator state (checked by digest)"
            if pairing.get("paired")
            else f"**start states differ** in episodes {pairing.get('mismatched_episodes')}: NOT a paired comparison"
        )
    if not meta:
        return ""
    return (
        ", ".join(meta) + ". Success intervals are 95% Wilson, return intervals 95% Student t; "
        "returns are undiscounted episode returns (the discounted return at t = 0 beside them)."
        + ("" if has_success else " This task has no success signal: arms are compared by return.")
    )


Table = tuple[list[str], list[list[str]], str]  # header, rows, alignment ('l'/'r' per column)


def arms_table(online: Mapping[str, Any]) -> Table | None:
    arms = sorted_arms(online)
    if not arms:
        return None
    has_success = online.get("has_success", True)
    rows = []
    for a in arms:
        lo, hi = a.get("ci_low"), a.get("ci_high")
        ci = "n/a" if is_missing(lo) or is_missing(hi) else f"[{pct(lo)}, {pct(hi)}]"
        rlo, rhi = a.get("return_ci_low"), a.get("return_ci_high")
        rci = "n/a" if is_missing(rlo) or is_missing(rhi) else f"[{fmt(rlo, 2)}, {fmt(rhi, 2)}]"
        row = [str(a["arm"]), str(int(a["n"]))]
        if has_success:
            row += [pct(a.get("success_rate")), ci]
        rows.append(row + [fmt(a.get("mean_return"), 2), rci, fmt(a.get("mean_discounted_return"), 3), fmt(a.get("episodes"))])
    header = ["Arm", "N"] + (["Success %", "95% CI (%)"] if has_success else [])
    header += ["Return", "95% CI", "Discounted return", "Episodes"]
    return header, rows, "l" + "r" * (len(header) - 1)


VS_BASE_NOTE = (
    "Return difference: mean over starts of (arm − base), 95% t-interval; McNemar p: success on the same "
    "starts, by the exact binomial test on the discordant starts when fewer than 25 differ (test: exact), "
    "else chi-square with continuity correction (test: chi2_cc)."
)


def vs_base_table(online: Mapping[str, Any]) -> Table | None:
    vs = online.get("vs_base") or []
    if not vs:
        return None
    has_success = online.get("has_success", True)
    rows = []
    for c in vs:
        row = [
            str(c["arm"]),
            str(int(c["n"])),
            fmt(c.get("return_difference"), 3),
            f"[{fmt(c.get('return_diff_ci_low'), 3)}, {fmt(c.get('return_diff_ci_high'), 3)}]",
        ]
        if has_success:
            diff = c.get("success_difference")
            row += [
                "n/a" if is_missing(diff) else f"{100 * diff:+.1f}",
                fmt_p(c.get("mcnemar_p")),
                str(c.get("mcnemar_test") or "n/a"),
            ]
        rows.append(row)
    header = ["Arm", "N", "Return − base", "95% CI"] + (["Success − base (points)", "McNemar p", "test"] if has_success else [])
    return header, rows, "l" + "r" * (len(header) - 1)


def headroom_line(online: Mapping[str, Any]) -> str:
    headroom = per_n(online, "headroom_captured")
    if not headroom:
        return ""
    return (
        "Headroom captured = (reranked − base) / (oracle − base), at the same N: "
        + ", ".join(f"N={n}: {pct(h)}" + ("" if is_missing(h) else "%") for n, h in sorted(headroom.items()))
        + "."
    )


def metric_rows(sec: Mapping[str, Any], spec: Sequence[tuple[str, str]]) -> list[list[str]]:
    return [[label, fmt(sec[key])] for key, label in spec if key in sec]


def offline_table(offline: Mapping[str, Any]) -> Table | None:
    rows = metric_rows(offline, OFFLINE_ROWS)
    return (["Metric", "Value"], rows, "lr") if rows else None


BRANCHED_NOTE = (
    "States are drawn where the base policy's candidates differ; metrics are over the informative "
    "states (some candidate's true return differs from another's), with bootstrap 95% intervals over "
    "states. Regret ratio: the critic pick's regret divided by a uniform random pick's "
    "(0 = always best, 1 = no better than random)."
)


def branched_table(branched: Mapping[str, Any]) -> Table | None:
    rows = []
    for key, label in BRANCHED_ROWS:
        if key not in branched:
            continue
        ci = branched.get(key + "_ci")
        cell = fmt(branched[key])
        if isinstance(ci, Sequence) and len(ci) == 2:
            cell += f" [{fmt(ci[0])}, {fmt(ci[1])}]"
        rows.append([label, cell])
    return (["Metric", "Value"], rows, "lr") if rows else None


def video_caption(item: Mapping[str, Any]) -> str:
    """``episode 3: base failure, reranked-of-16 success; same start 1a2b3c4d``."""
    arms = ", ".join(f"{a['label']} {'success' if a['success'] else 'failure'}" for a in item.get("arms", []))
    same = "same start" if item.get("same_start", True) else "DIFFERENT starts"
    return f"episode {item['episode']}: {arms}; {same} {str(item.get('start_digest') or '')[:8]}"
