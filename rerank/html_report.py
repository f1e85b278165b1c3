"""``report.html``: the evaluation report as one static page (no server, no script, no network).

Written next to ``report.md`` from the same report dict (:func:`rerank.report.write_report` calls
:func:`write_html`). It opens with the headline (:mod:`rerank.headline`: the verdict in words, the
base, the best reranked arm, the oracle, the headroom captured and the paired p-value, each figure a
``<div class="fig" data-key=... data-value=...>`` holding the raw number, beside the success-vs-N
plot), then the same tables (the cells come from :mod:`rerank.report_tables`), the plots,
the episode videos (``<video>`` of the MP4, its GIF as the fallback, the mid-episode frame as the
poster, the frame strip; under each player its footer, the start digest and the score colour
scale, where the player's controls do not cover it) and one row per evaluated start: its episode,
its start-state digest, each arm's outcome, and a link to its video where one was rendered. Every
link is relative, so the run folder can be moved, zipped or served as it is and the page opens
from ``file://``.
"""

from __future__ import annotations

import html
import json
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from rerank.headline import ALPHA, headline, headline_cells
from rerank.report_tables import (
    BRANCHED_NOTE,
    VS_BASE_NOTE,
    Table,
    arms_table,
    branched_table,
    headroom_line,
    offline_table,
    online_meta,
    video_caption,
    vs_base_table,
)

_CSS = """
body { font-family: system-ui, -apple-system, "DejaVu Sans", sans-serif; margin: 0; color: #1d1f23; background: #f6f6f4; }
header { background: #23262d; color: #f2f2f2; padding: 14px 24px; }
header h1 { margin: 0 0 4px 0; font-size: 22px; }
header p { margin: 0; color: #c9ccd2; font-size: 14px; }
nav a { color: #9ecbff; margin-right: 14px; font-size: 14px; }
main { padding: 8px 24px 32px 24px; max-width: 1320px; }
h2 { margin-top: 28px; border-bottom: 2px solid #d9d9d4; padding-bottom: 4px; }
table { border-collapse: collapse; margin: 10px 0 14px 0; background: white; font-size: 14px; }
th, td { border: 1px solid #d6d6d0; padding: 4px 9px; }
th { background: #ecece7; text-align: left; }
td.r, th.r { text-align: right; font-variant-numeric: tabular-nums; }
td.ok { color: #137333; font-weight: 600; } td.bad { color: #b3261e; font-weight: 600; }
code { font-size: 13px; }
p.note { color: #55585e; font-size: 14px; max-width: 980px; }
.row { display: flex; flex-wrap: wrap; gap: 8px 28px; align-items: flex-start; }
.row > div.tables { flex: 0 0 auto; max-width: 800px; } .row > div.plots { flex: 0 0 auto; }
.plots img { max-width: 380px; margin: 4px 12px 4px 0; border: 1px solid #ddd; background: white; }
figure.video { display: inline-block; margin: 8px 16px 16px 0; vertical-align: top; }
figure.video video { border: 1px solid #bbb; background: black; display: block; }
figure.strip { margin: 6px 0 14px 0; } figure.strip img { max-width: 100%; border: 1px solid #bbb; display: block; }
figcaption { font-size: 14px; margin-top: 4px; }
details pre { background: white; border: 1px solid #ddd; padding: 8px; font-size: 12px; overflow-x: auto; }
section.headline { display: flex; flex-wrap: wrap; gap: 12px 28px; align-items: flex-start; margin: 18px 0 6px 0; }
section.headline > div.summary { flex: 1 1 460px; max-width: 620px; }
p.verdict { font-size: 19px; line-height: 1.4; margin: 0 0 14px 0; padding: 12px 16px; border-left: 6px solid #888; background: white; }
p.verdict.gain { border-color: #137333; } p.verdict.none { border-color: #6b6f76; }
p.verdict.warning { border-color: #c26401; background: #fff6e8; } p.verdict.loss { border-color: #b3261e; background: #fdeceb; }
div.figs { display: grid; grid-template-columns: repeat(auto-fill, minmax(180px, 1fr)); gap: 10px; }
div.fig { background: white; border: 1px solid #d6d6d0; padding: 8px 12px; }
div.fig .k { font-size: 13px; color: #55585e; } div.fig .v { font-size: 26px; font-weight: 650; font-variant-numeric: tabular-nums; }
div.fig .d { font-size: 12px; color: #55585e; }
img.headline-plot { width: 600px; max-width: 100%; border: 1px solid #ddd; background: white; }
div.video-footer { font-size: 13px; color: #33363b; margin-top: 4px; line-height: 1.5; }
span.scale { display: inline-block; width: 120px; height: 10px; vertical-align: middle; border: 1px solid #999;
  background: linear-gradient(to right, #a50026, #f46d43, #fee08b, #d9ef8b, #66bd63, #006837); }
"""


def _e(x: Any) -> str:
    return html.escape(str(x), quote=True)


def _inline(text: str) -> str:
    """Escaped text with markdown's **bold** and `code` as HTML."""
    out = _e(text)
    out = re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", out)
    return re.sub(r"`(.+?)`", r"<code>\1</code>", out)


def _table(table: Table | None, cls: str = "") -> list[str]:
    if table is None:
        return []
    header, rows, align = table
    al = lambda i: ' class="r"' if i < len(align) and align[i] == "r" else ""  # noqa: E731
    out = [
        f'<table class="{cls}"><thead><tr>'
        + "".join(f"<th{al(i)}>{_e(h)}</th>" for i, h in enumerate(header))
        + "</tr></thead><tbody>"
    ]
    out += ["<tr>" + "".join(f"<td{al(i)}>{_e(c)}</td>" for i, c in enumerate(r)) + "</tr>" for r in rows]
    return out + ["</tbody></table>"]


def _subtitle(report: Mapping[str, Any]) -> str:
    cfg = report.get("config") or {}
    parts = []
    task = (cfg.get("task") or {}).get("name") if isinstance(cfg.get("task"), Mapping) else cfg.get("task")
    if task:
        parts.append(f"task {task}")
    policy = cfg.get("policy")
    if isinstance(policy, Mapping) and policy.get("name"):
        parts.append(f"base policy {policy['name']}")
    if cfg.get("critic_path"):
        parts.append(f"critic {Path(str(cfg['critic_path'])).parent.name}/{Path(str(cfg['critic_path'])).name}")
    online = report.get("online") or {}
    if online.get("variants"):
        parts.append(f"{online['variants']} variants")
    if online.get("episodes"):
        parts.append(f"{online['episodes']} paired episodes")
    return ", ".join(parts)


def _headline(report: Mapping[str, Any], plots: Sequence[Path]) -> list[str]:
    """The page's opening: the verdict, the headline figures and the success-vs-N plot beside them;
    nothing without an online base arm."""
    h = headline(report)
    if h is None:
        return []
    figs = []
    for c in headline_cells(h):
        raw = "" if c.raw is None else f' data-value="{_e(repr(float(c.raw)))}"'
        figs.append(
            f'<div class="fig" data-key="{_e(c.key)}"{raw}><div class="k">{_e(c.label)}</div>'
            f'<div class="v">{_e(c.value)}</div><div class="d">{_e(c.detail)}</div></div>'
        )
    out = [
        '<section class="headline" id="headline"><div class="summary">',
        f'<p class="verdict {_e(h.verdict.level)}" data-level="{_e(h.verdict.level)}">{_e(h.verdict.text)}</p>',
        '<div class="figs">',
        *figs,
        "</div>",
        f'<p class="note">Significant: paired p &lt; {ALPHA:g} against the base on the same starts (every arm in the '
        "tables below).</p></div>",
    ]
    plot = next((p for p in plots if p.name == "success_vs_n.png"), None)
    if plot is not None:
        out.append(f'<div><img class="headline-plot" src="{_e(plot.name)}" alt="success rate vs N"></div>')
    return out + ["</section>"]


def _video_footer(v: Mapping[str, Any]) -> str:
    """The footer the frames of a report's video leave out: its start digest and what the colours mean."""
    if not v.get("footer"):
        return ""
    scale = (
        'critic score: low <span class="scale"></span> high, thick = chosen'
        if v.get("scores", True)
        else "white path: the chunk being executed"
    )
    return f'<div class="video-footer">{_e(v["footer"])}<br>{scale}</div>'


def _videos(videos: Sequence[Mapping[str, Any]]) -> list[str]:
    out = [
        '<h2 id="videos">Episode videos</h2>',
        '<p class="note">Base and reranked from the same start (digest checked), replayed from their recorded joint '
        "commands. At each decision of the reranked arm its N candidate tool paths are drawn into the scene coloured "
        "by the critic's score (red low, green high), the chosen one thicker; the base shows the chunk it executes, "
        "white. Top: the task camera (the policy frame), zoomed on the workspace; below: the overview camera; each "
        "view is labelled with its camera. Under each player: the start digest and the colour scale.</p>",
    ]
    out.append('<div class="row">')
    for v in videos:
        cap = video_caption(v)
        w = int(v.get("width") or 0) or None
        width = f' width="{w}"' if w else ""
        poster = f' poster="{_e(v["poster"])}"' if v.get("poster") else ""
        fallback = f'<img src="{_e(v["gif"])}" alt="{_e(cap)}">' if v.get("gif") else _e(cap)
        links = [f'<a href="{_e(v["mp4"])}">MP4</a>'] + ([f'<a href="{_e(v["gif"])}">GIF</a>'] if v.get("gif") else [])
        style = f' style="max-width: {w}px"' if w else ""
        out += [
            f'<figure class="video" id="video-{int(v["episode"])}"{style}>',
            f'<video controls muted loop preload="metadata"{width}{poster}><source src="{_e(v["mp4"])}" type="video/mp4">'
            f"{fallback}</video>",
            _video_footer(v),
            f"<figcaption>{_e(cap)} ({' · '.join(links)})</figcaption></figure>",
        ]
    out.append("</div>")
    for v in videos:  # the frame strips, full width: the decisions and the outcome at a glance
        if v.get("strip"):
            out += [
                f'<figure class="strip"><img class="strip" src="{_e(v["strip"])}" alt="frames of episode {int(v["episode"])}">',
                f"<figcaption>Frames of episode {int(v['episode'])} at the reranked arm's decisions and its end.</figcaption></figure>",
            ]
    return out


def _episodes(online: Mapping[str, Any], videos: Sequence[Mapping[str, Any]]) -> list[str]:
    rows = online.get("per_episode") or []
    if not rows:
        return []
    has_success = online.get("has_success", True)
    arms = []
    for r in rows:
        arms += [a for a in r.get("outcomes", {}) if a not in arms]
    linked = {int(v["episode"]): v for v in videos}
    out = [
        '<h2 id="episodes">Episodes</h2>',
        '<p class="note">One row per start: the digest of its simulator state (every arm started from it) and each '
        "arm's outcome" + (" (success, or failure; the step it ended at)" if has_success else " (return)") + ".</p>",
        '<table class="episodes"><thead><tr><th class="r">Episode</th><th>Start state</th>'
        + "".join(f"<th>{_e(a)}</th>" for a in arms)
        + "<th>Video</th></tr></thead><tbody>",
    ]
    for r in rows:
        e = int(r["episode"])
        cells = [f'<td class="r">{e}</td>', f"<td><code>{_e(str(r.get('start_digest') or '')[:16])}</code></td>"]
        for a in arms:
            o = r["outcomes"].get(a)
            if o is None:
                cells.append("<td></td>")
            elif has_success:
                cls, word = ("ok", "success") if o["success"] else ("bad", "failure")
                cells.append(f'<td class="{cls}">{word} <small>({int(o.get("steps", 0))} steps)</small></td>')
            else:
                cells.append(f'<td class="r">{float(o["return"]):.2f}</td>')
        cells.append(
            f'<td><a href="#video-{e}">video</a> · <a href="{_e(linked[e]["mp4"])}">MP4</a></td>' if e in linked else "<td></td>"
        )
        out.append("<tr>" + "".join(cells) + "</tr>")
    return out + ["</tbody></table>"]


def _plots(plots: Sequence[Path], names: Sequence[str]) -> list[str]:
    shown = [p for p in plots if p.name in names]
    if not shown:
        return []
    return ['<div class="plots">'] + [f'<img src="{_e(p.name)}" alt="{_e(p.stem)}">' for p in shown] + ["</div>"]


def render_html(report: Mapping[str, Any], plots: Sequence[Path] = ()) -> str:
    """The page for ``report`` (sections it lacks are left out); ``plots``: the PNGs written beside it."""
    online, offline, branched = report.get("online") or {}, report.get("offline") or {}, report.get("branched") or {}
    videos = report.get("videos") or []
    sections = [
        ("headline", "Headline", headline(report) is not None),
        ("online", "Online", bool(online.get("arms"))),
        ("videos", "Videos", bool(videos)),
        ("episodes", "Episodes", bool(online.get("per_episode"))),
        ("offline", "Offline", bool(offline)),
        ("branched", "Branched", bool(branched)),
        ("provenance", "Provenance", bool(report.get("hashes") or report.get("config"))),
    ]
    opening = _headline(report, plots)
    body = opening + [f'<p class="note"><strong>{_e(w)}</strong></p>' for w in report.get("warnings") or []]  # said first
    if online.get("arms"):
        body += [
            '<h2 id="online">Online evaluation</h2>',
            f'<p class="note">{_inline(online_meta(online))}</p>',
            '<div class="row"><div class="tables">',
        ]
        body += _table(arms_table(online), "arms")
        vs = vs_base_table(online)
        if vs:
            body += ["<h3>Against base, paired by start</h3>", f'<p class="note">{_e(VS_BASE_NOTE)}</p>'] + _table(vs, "vs-base")
        head = headroom_line(online)
        if head:
            body += [f"<p>{_inline(head)}</p>"]
        body += ["</div>"] + ([] if opening else _plots(plots, ["success_vs_n.png"])) + ["</div>"]  # else in the headline
    body += _videos(videos) if videos else []
    body += _episodes(online, videos)
    if offline:
        body += ['<h2 id="offline">Offline evaluation (held-out episodes)</h2>'] + _table(offline_table(offline), "offline")
        body += _plots(plots, ["pred_vs_observed.png", "calibration.png"])
    if branched:
        body += ['<h2 id="branched">Offline evaluation (branched rollouts)</h2>', f'<p class="note">{_e(BRANCHED_NOTE)}</p>']
        body += _table(branched_table(branched), "branched") + _plots(plots, ["ranking_example.png"])
    if report.get("hashes") or report.get("config"):
        body += ['<h2 id="provenance">Provenance</h2>']
        hashes = report.get("hashes") or {}
        if hashes:
            body += _table((["Item", "Hash"], [[str(k), str(v)] for k, v in hashes.items()], "ll"), "hashes")
        if report.get("config"):
            body += [
                "<details><summary>Config</summary><pre>"
                + _e(json.dumps(report["config"], indent=2, sort_keys=True, default=str))
                + "</pre></details>"
            ]
    nav = " ".join(f'<a href="#{k}">{_e(t)}</a>' for k, t, shown in sections if shown)
    return "\n".join(
        [
            "<!DOCTYPE html>",
            '<html lang="en"><head><meta charset="utf-8">',
            '<meta name="viewport" content="width=device-width, initial-scale=1">',
            "<title>chunk-rerank evaluation report</title>",
            f"<style>{_CSS}</style></head><body>",
            "<header><h1>chunk-rerank evaluation report</h1>",
            f"<p>{_e(_subtitle(report))}</p>",
            f"<nav>{nav}</nav></header>",
            "<main>",
            *body,
            "</main></body></html>",
            "",
        ]
    )


def write_html(report: Mapping[str, Any], out_dir: Path, plots: Sequence[Path] = ()) -> Path:
    """Write ``out_dir/report.html``; returns its path."""
    path = Path(out_dir) / "report.html"
    path.write_text(render_html(report, plots), encoding="utf-8")
    return path
