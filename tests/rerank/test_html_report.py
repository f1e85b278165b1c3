"""report.html opened in a real headless Chromium (Debian's package): it renders, shows its video's
poster, the browser decodes and plays the MP4 it links, the page opens with the headline, and each
video's footer lies below its player (where the player's controls cannot cover it)."""

import html
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from rerank.report import write_report
from rerank.videos import video_name, write_gif, write_mp4

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="Chromium is not installed (apt-get install -y chromium; .ci/run installs it)"
)
MAGENTA = (230, 20, 200)
NAME = video_name(0)


def chromium(tmp: Path, *args: str) -> subprocess.CompletedProcess:
    """Headless Chromium as root on a closed network: no sandbox, GPU, background traffic or profile."""
    profile = tmp / f"profile{len(list(tmp.glob('profile*')))}"
    profile.mkdir()
    cmd = [
        CHROMIUM,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--hide-scrollbars",
        f"--user-data-dir={profile}",
        *args,
    ]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=180)


def _report(out: Path) -> dict:
    frames = [np.tile(np.array(MAGENTA, np.uint8), (96, 160, 1)) for _ in range(12)]
    for i, f in enumerate(frames):
        f[:, : 10 * i] = 40
    (out / "videos").mkdir(parents=True)
    write_mp4(frames, out / "videos" / f"{NAME}.mp4", fps=12)
    write_gif(frames, out / "videos" / f"{NAME}.gif", fps=12, scale=0.5)
    Image.fromarray(frames[0]).save(out / "videos" / f"{NAME}_poster.png")
    arms = [
        {"arm": "base", "n": 1, "success_rate": 0.5, "ci_low": 0.2, "ci_high": 0.8, "mean_return": 0.5, "episodes": 2},
        {"arm": "reranked", "n": 4, "success_rate": 1.0, "ci_low": 0.34, "ci_high": 1.0, "mean_return": 1.0, "episodes": 2},
    ]
    per = [
        {
            "episode": e,
            "start_digest": d,
            "outcomes": {
                "base": {"success": e == 1, "return": float(e == 1), "steps": 120 - 60 * e},
                "reranked-of-4": {"success": True, "return": 1.0, "steps": 40},
            },
        }
        for e, d in ((0, "0123456789abcdef"), (1, "fedcba9876543210"))
    ]
    video = {
        "episode": 0,
        "start_digest": "0123456789abcdef",
        "same_start": True,
        "arms": [
            {"label": "base", "success": False, "return": 0.0, "steps": 120},
            {"label": "reranked-of-4", "success": True, "return": 1.0, "steps": 40},
        ],
        "mp4": f"videos/{NAME}.mp4",
        "gif": f"videos/{NAME}.gif",
        "poster": f"videos/{NAME}_poster.png",
        "frames": 12,
        "width": 160,
        "height": 96,
        "footer": "same start in every arm: state 01234567 (digests match)",
        "scores": True,
    }
    return {
        "config": {"task": {"name": "lift_cube"}, "policy": {"name": "scripted"}, "critic_path": "/runs/lift_mc/critic.pt"},
        "online": {
            "variants": "unseen",
            "episodes": 2,
            "arms": arms,
            "per_episode": per,
            "vs_base": [
                {
                    "arm": "reranked",
                    "n": 4,
                    "episodes": 2,
                    "return_difference": 0.5,
                    "return_diff_ci_low": -5.9,
                    "return_diff_ci_high": 6.9,
                    "return_diff_p": 0.5,
                    "success_difference": 0.5,
                    "mcnemar_p": 1.0,
                    "mcnemar_test": "exact",
                }
            ],
            "pairing": {"paired": True, "checked_episodes": 2, "jobs": 2, "mismatched_episodes": []},
        },
        "offline": {"spearman": 0.61, "auroc": 0.97, "n_decisions": 30},
        "videos": [video],
    }


def test_report_html_renders_in_chromium_with_its_video(tmp_path):
    out = tmp_path / "run"
    paths = write_report(_report(out), out)
    page = out / "report.html"
    assert paths[-1] == page
    shot = tmp_path / "shot.png"
    # tall enough for the headline (verdict, figures, plot) and the tables above the videos
    r = chromium(tmp_path, "--window-size=1000,2400", "--virtual-time-budget=4000", f"--screenshot={shot}", page.as_uri())
    assert shot.exists(), r.stderr[-2000:]
    img = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    assert img.shape == (2400, 1000, 3)
    assert img.std() > 20 and len(np.unique(img.reshape(-1, 3), axis=0)) > 200, "a blank page"
    magenta = (np.abs(img - np.array(MAGENTA)).sum(-1) < 60).sum()
    assert magenta > 800, f"the video's poster (or first frame) is not on the page ({magenta} magenta pixels)"

    text = page.read_text()
    assert "reranked-of-4" in text and 'href="#video-0"' in text and "0123456789abcdef" in text and "<script" not in text

    # the browser decodes the MP4 the page links (a probe page next to it, the report itself has no script)
    probe = out / "probe.html"
    probe.write_text(
        f'<!DOCTYPE html><html><body><video id="v" muted preload="auto" src="videos/{NAME}.mp4"></video>'
        '<pre id="out">pending</pre><script>const v = document.getElementById("v"), o = document.getElementById("out");'
        'v.addEventListener("loadeddata", () => { o.textContent = "loaded " + v.videoWidth + "x" + v.videoHeight; });'
        'v.addEventListener("error", () => { o.textContent = "error " + (v.error && v.error.code); });</script></body></html>'
    )
    dom = chromium(tmp_path, "--virtual-time-budget=8000", "--dump-dom", probe.as_uri()).stdout
    got = re.search(r'<pre id="out">([^<]*)</pre>', dom)
    assert got and got.group(1) == "loaded 160x96", got.group(1) if got else dom[-500:]


def test_report_html_opens_with_the_headline_and_puts_the_video_footer_below_the_player(tmp_path):
    """Laid out by Chromium: the headline (verdict and figures) at the top of the first screen,
    before the tables, and each video's footer under its player, not inside the player's box."""
    out = tmp_path / "run"
    write_report(_report(out), out)
    assert "No arm differs significantly from the base" in (out / "report.html").read_text()
    probe = out / "layout.html"  # report.html in a frame, measured by a script of the probe (the report has none)
    probe.write_text(
        '<!DOCTYPE html><html><body style="margin:0"><iframe id="f" src="report.html" style="width:1280px;height:1600px;border:0">'
        '</iframe><pre id="out">pending</pre><script>document.getElementById("f").addEventListener("load", () => {'
        'const d = document.getElementById("f").contentDocument, box = s => d.querySelector(s).getBoundingClientRect();'
        'const v = box("figure.video video"), f = box("div.video-footer"), h = box("#headline"), o = box("#online");'
        'document.getElementById("out").textContent = JSON.stringify({verdict_top: box("p.verdict").top, headline_top: h.top,'
        "online_top: o.top, video_bottom: v.bottom, footer_top: f.top, footer_left: f.left, video_left: v.left,"
        'footer_text: d.querySelector("div.video-footer").textContent, figs: d.querySelectorAll("div.fig").length}); });'
        "</script></body></html>"
    )
    dom = chromium(tmp_path, "--allow-file-access-from-files", "--virtual-time-budget=6000", "--dump-dom", probe.as_uri()).stdout
    got = re.search(r'<pre id="out">([^<]*)</pre>', dom)
    assert got and got.group(1) != "pending", dom[-800:]
    m = json.loads(html.unescape(got.group(1)))
    assert m["headline_top"] < m["online_top"] and m["verdict_top"] < 250, m
    assert m["figs"] == 3, "the base, the best reranked arm and the paired p (no oracle was measured, so no headroom)"
    assert m["footer_top"] >= m["video_bottom"] - 0.5, f"the footer overlaps the player: {m}"
    assert (
        abs(m["footer_left"] - m["video_left"]) < 2
        and "state 01234567" in m["footer_text"]
        and "critic score" in m["footer_text"]
    )


def test_the_example_report_tool_writes_small_relative_docs_and_the_screenshot(tmp_path):
    """tools/example_report.py: docs/example_report without the videos, paths under the run's root
    relative, and the head of the run's report.html as a PNG under 500 kB."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tools"))
    import example_report as tool

    root = tmp_path / "work"
    run = root / "runs" / "eval"
    report = _report(run)
    report["config"]["critic_path"] = str(root / "runs" / "lift_mc" / "critic.pt")
    write_report(report, run)
    (run / "report.json").write_text(json.dumps(report))
    docs = tmp_path / "docs"
    (docs / "example_report").mkdir(parents=True)
    (docs / "example_report" / "ranking_example.png").write_bytes(b"stale")  # a plot this run does not draw
    tool.main([str(run), "--root", str(root), "--docs", str(docs)])
    written = sorted(p.name for p in (docs / "example_report").iterdir())
    assert written == ["report.html", "report.json", "report.md", "success_vs_n.png"]
    saved = json.loads((docs / "example_report" / "report.json").read_text())
    assert "videos" not in saved and saved["config"]["critic_path"] == "runs/lift_mc/critic.pt"
    assert "video" not in (docs / "example_report" / "report.md").read_text().lower().split("## config")[0]
    shot = Image.open(docs / "report_screenshot.png")
    assert shot.size == tool.SHOT_SIZE and (docs / "report_screenshot.png").stat().st_size < tool.MAX_BYTES
