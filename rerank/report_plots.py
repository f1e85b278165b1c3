"""The evaluation report's PNG plots: success rate against N, the critic's prediction against the
observed return, the reliability diagram and one state's candidates ranked. Each is drawn on a
:class:`matplotlib.figure.Figure` with the Agg canvas (the global pyplot backend is not changed, no
figure is left open) and skipped (``None``) where its data is missing from the report."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import FixedLocator, NullLocator, PercentFormatter

from rerank import metrics
from rerank.report_tables import ARM_ORDER, sorted_arms, fmt, is_missing

_ARM_STYLE = {
    "base": {"color": "0.35", "marker": "s"},
    "random": {"color": "tab:orange", "marker": "v"},
    "reranked": {"color": "tab:blue", "marker": "o"},
    "oracle": {"color": "tab:green", "marker": "^"},
}
_DPI = 120


def _vector(sec: Mapping[str, Any], key: str, where: str) -> np.ndarray:
    if key not in sec:
        raise ValueError(f"{where} needs a {key!r} list, got keys {sorted(sec)}")
    a = np.asarray(sec[key], dtype=float)
    if a.ndim != 1:
        raise ValueError(f"{where}[{key!r}] must be a flat list, got shape {a.shape}")
    return a


def _paired_vectors(sec: Mapping[str, Any], keys: Sequence[str], where: str) -> list[np.ndarray]:
    vecs = [_vector(sec, k, where) for k in keys]
    lengths = {k: v.size for k, v in zip(keys, vecs)}
    if len(set(lengths.values())) != 1:
        raise ValueError(f"{where} lists must have equal lengths, got {lengths}")
    return vecs


def _new_figure(width: float = 6.4, height: float = 4.8) -> Figure:
    fig = Figure(figsize=(width, height), dpi=_DPI)
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=_DPI)
    return path


def _rate_bounds(arm: Mapping[str, Any]) -> tuple[float, float, float]:
    rate = arm.get("success_rate")
    rate = math.nan if is_missing(rate) else float(rate)
    lo = arm.get("ci_low")
    hi = arm.get("ci_high")
    lo = rate if is_missing(lo) else float(lo)
    hi = rate if is_missing(hi) else float(hi)
    return rate, lo, hi


_LABELS = {
    "random": "random-of-N (uniform pick)",
    "reranked": "reranked-of-N (critic's pick)",
    "oracle": "oracle (best of N base draws)",
}
_FONT = {"title": 15, "label": 13, "tick": 12, "legend": 12, "note": 11}


def _arm_series(rows: Sequence[Mapping[str, Any]], offset: float) -> tuple[np.ndarray, ...]:
    """x (N, nudged by ``offset``), rate and its interval bounds of one arm's rows."""
    x = np.array([int(a["n"]) for a in rows], dtype=float) * offset
    bounds = np.array([_rate_bounds(a) for a in rows])
    return x, bounds[:, 0], bounds[:, 1], bounds[:, 2]


def plot_success_vs_n(online: Mapping[str, Any], path: Path) -> Path | None:
    """Success rate against N (log2 axis) on a full 0-100% axis: every arm with its 95% Wilson
    interval as error bars, the base (N = 1) as a horizontal reference line with its interval as a
    band, the reranked rates written at their points, the legend below the axes (off the data)."""
    arms = [a for a in sorted_arms(online) if not is_missing(a.get("success_rate"))]
    if not arms:
        return None
    base = [a for a in arms if a["arm"] == "base"]
    others = [a for a in arms if a["arm"] != "base"]
    ns = sorted({int(a["n"]) for a in others}) or [1]
    x_lo, x_hi = min(ns) / 1.5, max(ns) * 1.5

    fig = Figure(figsize=(9.0, 6.4), dpi=_DPI, layout="constrained")  # constrained: room for the legend outside
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    if base:
        _draw_base_line(ax, base[0], x_hi)
    _draw_arm_series(ax, others)
    _set_success_axes(ax, online, ns, x_lo, x_hi)
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=min(3, len(labels)), fontsize=_FONT["legend"], frameon=False)
    fig.savefig(path, dpi=_DPI)  # constrained layout: no tight_layout
    return path


def _draw_base_line(ax: Axes, base: Mapping[str, Any], x_hi: float) -> None:
    """The base arm (protocol: one, N = 1) as the reference every other arm is read against: its rate and interval band."""
    rate, lo, hi = _rate_bounds(base)
    style = _ARM_STYLE["base"]
    ax.axhspan(lo, hi, color=style["color"], alpha=0.12, lw=0, label="base 95% CI")
    ax.axhline(rate, color=style["color"], ls="--", lw=2.0, label=f"base (N=1): {rate:.1%}")
    ax.annotate(
        f"base {rate:.1%}",
        (x_hi, rate),
        xytext=(-4, 4),
        textcoords="offset points",
        ha="right",
        va="bottom",
        fontsize=_FONT["note"],
        color=style["color"],
    )


def _draw_arm_series(ax: Axes, others: Sequence[Mapping[str, Any]]) -> None:
    """Every other arm against N with its error bars, in the report's arm order; the reranked rates written out."""
    names = [n for n in ARM_ORDER if n != "base"]
    names += sorted({a["arm"] for a in others} - set(names))
    present = [n for n in names if any(a["arm"] == n for a in others)]
    # small multiplicative offsets so overlapping intervals at one N stay distinguishable
    offsets = {n: 2 ** (0.07 * (i - (len(present) - 1) / 2)) for i, n in enumerate(present)}
    for name in present:
        x, y, lo, hi = _arm_series([a for a in others if a["arm"] == name], offsets[name])
        style = _ARM_STYLE.get(name, {"marker": "D"})
        ax.errorbar(
            x,
            y,
            yerr=np.vstack([y - lo, hi - y]),
            label=_LABELS.get(name, name),
            capsize=5,
            lw=2.2,
            ms=8,
            elinewidth=1.6,
            **style,
        )
        if name == "reranked":  # the arm the report is about: its rates readable without the axis
            for xi, yi in zip(x, y):
                ax.annotate(
                    f"{yi:.0%}",
                    (xi, yi),
                    xytext=(7, -4),
                    textcoords="offset points",
                    ha="left",
                    va="top",
                    fontsize=_FONT["note"],
                    color=style["color"],
                    fontweight="bold",
                )


def _set_success_axes(ax: Axes, online: Mapping[str, Any], ns: Sequence[int], x_lo: float, x_hi: float) -> None:
    """The axes a success rate is read on: N on a log2 scale at the evaluated Ns, the whole 0-100% range, the title."""
    ax.set_xscale("log", base=2)
    ax.set_xlim(x_lo, x_hi)
    ax.xaxis.set_major_locator(FixedLocator(ns))
    ax.xaxis.set_minor_locator(NullLocator())
    ax.set_xticklabels([str(n) for n in ns])
    ax.set_ylim(-0.02, 1.04)  # the whole scale: a gain is read against 0-100%, not a zoomed window
    ax.yaxis.set_major_formatter(PercentFormatter(1.0))
    ax.tick_params(labelsize=_FONT["tick"])
    ax.set_xlabel("N (candidate chunks per decision, log₂ scale)", fontsize=_FONT["label"])
    ax.set_ylabel("Success rate (error bars: 95% Wilson CI)", fontsize=_FONT["label"])
    title = "Success rate vs N"
    details = [
        f"{online['variants']} variants" if online.get("variants") else None,
        f"{online['episodes']} episodes per arm" if online.get("episodes") else None,
    ]
    details = [d for d in details if d]
    if details:
        title += " (" + ", ".join(details) + ")"
    ax.set_title(title, fontsize=_FONT["title"])
    ax.grid(True, alpha=0.3)


def _lim_with_margin(*arrays: np.ndarray) -> tuple[float, float]:
    lo = min(float(np.min(a)) for a in arrays)
    hi = max(float(np.max(a)) for a in arrays)
    span = hi - lo if hi > lo else max(abs(hi), 1.0)
    return lo - 0.05 * span, hi + 0.05 * span


def plot_pred_vs_observed(offline: Mapping[str, Any], path: Path) -> Path | None:
    """Scatter of predicted value against observed return with the y = x line."""
    scatter = offline.get("scatter")
    if not scatter:
        return None
    pred, observed = _paired_vectors(scatter, ("pred", "observed"), "offline['scatter']")
    if pred.size == 0:
        return None
    fig = _new_figure(5.6, 5.2)
    ax = fig.add_subplot()
    alpha = float(np.clip(30.0 / math.sqrt(pred.size), 0.15, 0.8))
    ax.scatter(observed, pred, s=12, alpha=alpha, color="tab:blue", edgecolors="none", label=f"decisions (n={pred.size})")
    lo, hi = _lim_with_margin(pred, observed)
    ax.plot([lo, hi], [lo, hi], color="k", ls="--", lw=1, label="y = x")
    ax.set_xlim(lo, hi)
    ax.set_ylim(lo, hi)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("Observed return-to-go")
    ax.set_ylabel("Predicted value (critic)")
    stats = [f"{label} = {fmt(offline[k])}" for k, label in (("spearman", "ρ"), ("r2", "R²")) if not is_missing(offline.get(k))]
    title = "Critic prediction vs observed return"
    ax.set_title(title + ("\n" + ", ".join(stats) if stats else ""))
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", fontsize="small")
    return _save(fig, path)


def plot_calibration(offline: Mapping[str, Any], path: Path) -> Path | None:
    """Reliability diagram (observed frequency vs mean predicted probability) plus bin counts."""
    calib = offline.get("calibration")
    if not calib:
        return None
    keys = ("centres", "predicted", "observed", "counts")
    centres, predicted, observed, counts = _paired_vectors(calib, keys, "offline['calibration']")
    if centres.size == 0:
        return None
    ok = np.isfinite(predicted) & np.isfinite(observed) & (counts > 0)
    width = float(np.min(np.diff(centres))) if centres.size > 1 else 1.0

    fig = _new_figure(5.6, 6.0)
    gs = fig.add_gridspec(2, 1, height_ratios=(3, 1), hspace=0.08)
    ax = fig.add_subplot(gs[0])
    axc = fig.add_subplot(gs[1], sharex=ax)
    ax.plot([0, 1], [0, 1], color="k", ls="--", lw=1, label="perfect calibration")
    ax.bar(
        centres[ok],
        observed[ok],
        width=0.9 * width,
        color="tab:blue",
        alpha=0.25,
        edgecolor="tab:blue",
        label="observed frequency per bin",
    )
    ax.plot(predicted[ok], observed[ok], "o-", color="tab:blue", ms=5, label="(mean predicted, observed)")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_ylabel("Observed success frequency")
    ax.tick_params(labelbottom=False)
    ece = offline.get("ece")
    ax.set_title("Reliability diagram" + ("" if is_missing(ece) else f" (ECE = {fmt(ece)})"))
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", fontsize="small")
    axc.bar(centres, counts, width=0.9 * width, color="0.5")
    axc.set_xlabel("Predicted success probability")
    axc.set_ylabel("Count")
    axc.grid(True, axis="y", alpha=0.3)
    fig.subplots_adjust(left=0.14, right=0.97, top=0.93, bottom=0.09)
    fig.savefig(path, dpi=_DPI)  # gridspec layout set by hand: no tight_layout
    return path


def _ranks_desc(v: np.ndarray) -> np.ndarray:
    """1-based rank with 1 = largest; ties share the smallest rank ("competition" ranking)."""
    return (v[None, :] > v[:, None]).sum(axis=1) + 1


def plot_ranking_example(branched: Mapping[str, Any], path: Path) -> Path | None:
    """One state's candidates: predicted vs true value, each labelled with its true/pred rank."""
    example = branched.get("example")
    if not example:
        return None
    pred, truth = _paired_vectors(example, ("pred", "truth"), "branched['example']")
    if pred.size == 0:
        return None
    r_true, r_pred = _ranks_desc(truth), _ranks_desc(pred)
    pick = int(np.argmax(pred))
    best = truth == truth.max()

    fig = _new_figure(6.4, 5.2)
    ax = fig.add_subplot()
    ax.scatter(truth, pred, s=36, color="tab:blue", zorder=2, label="candidate")
    ax.scatter(truth[best], pred[best], s=140, facecolors="none", edgecolors="tab:green", lw=2, zorder=3, label="truly best")
    ax.scatter([truth[pick]], [pred[pick]], s=220, marker="*", color="tab:red", zorder=4, label="critic's pick")
    fontsize = 8 if pred.size <= 16 else 6
    for i in range(pred.size):
        ax.annotate(
            f"{r_true[i]}/{r_pred[i]}",
            (truth[i], pred[i]),
            textcoords="offset points",
            xytext=(4, 4),
            fontsize=fontsize,
            color="0.2",
        )
    ax.set_xlabel("True value (mean return over rollouts)")
    ax.set_ylabel("Predicted value (critic)")
    rho = metrics.spearman(pred, truth) if pred.size > 1 else math.nan
    ax.set_title(
        f"One state's {pred.size} candidates (Spearman ρ = {fmt(rho)})\nlabels: true rank / predicted rank, 1 = best",
        fontsize="medium",
    )
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    return _save(fig, path)
