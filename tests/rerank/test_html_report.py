"""report.html opened in a real headless Chromium (Debian's package): it renders, shows its video's
poster, and the browser decodes and plays the MP4 it links."""

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from rerank.report import write_report
from rerank.videos import write_gif, write_mp4

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="Chromium is not installed (apt-get install -y chromium; .ci/run installs it)")
MAGENTA = (230, 20, 200)


def chromium(tmp: Path, *args: str) -> subprocess.CompletedProcess:
    """Headless Chromium as root on a closed network: no sandbox, GPU, background traffic or profile."""
    profile = tmp / f"profile{len(list(tmp.glob('profile*')))}"
    profile.mkdir()
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync", "--hide-scrollbars",
           f"--user-data-dir={profile}", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=180)


def _report(out: Path) -> dict:
    frames = [np.tile(np.array(MAGENTA, np.uint8), (96, 160, 1)) for _ in range(12)]
    for i, f in enumerate(frames):
        f[:, : 10 * i] = 40
    (out / "videos").mkdir(parents=True)
    write_mp4(frames, out / "videos" / "episode_0000.mp4", fps=12)
    write_gif(frames, out / "videos" / "episode_0000.gif", fps=12, scale=0.5)
    Image.fromarray(frames[0]).save(out / "videos" / "episode_0000_poster.png")
    arms = [{"arm": "base", "n": 1, "success_rate": 0.5, "ci_low": 0.2, "ci_high": 0.8, "mean_return": 0.5, "episodes": 2},
            {"arm": "reranked", "n": 4, "success_rate": 1.0, "ci_low": 0.34, "ci_high": 1.0, "mean_return": 1.0, "episodes": 2}]
    per = [{"episode": e, "start_digest": d, "outcomes": {"base": {"success": e == 1, "return": float(e == 1), "steps": 120 - 60 * e},
                                                           "reranked-of-4": {"success": True, "return": 1.0, "steps": 40}}}
           for e, d in ((0, "0123456789abcdef"), (1, "fedcba9876543210"))]
    video = {"episode": 0, "start_digest": "0123456789abcdef", "same_start": True,
             "arms": [{"label": "base", "success": False, "return": 0.0, "steps": 120},
                      {"label": "reranked-of-4", "success": True, "return": 1.0, "steps": 40}],
             "mp4": "videos/episode_0000.mp4", "gif": "videos/episode_0000.gif", "poster": "videos/episode_0000_poster.png",
             "frames": 12, "width": 160, "height": 96}
    return {"config": {"task": {"name": "lift_cube"}, "policy": {"name": "scripted"}, "critic_path": "/runs/lift_mc/critic.pt"},
            "online": {"variants": "unseen", "episodes": 2, "arms": arms, "per_episode": per,
                       "pairing": {"paired": True, "checked_episodes": 2, "jobs": 2, "mismatched_episodes": []}},
            "offline": {"spearman": 0.61, "auroc": 0.97, "n_decisions": 30}, "videos": [video]}


def test_report_html_renders_in_chromium_with_its_video(tmp_path):
    out = tmp_path / "run"
    paths = write_report(_report(out), out)
    page = out / "report.html"
    assert paths[-1] == page
    shot = tmp_path / "shot.png"
    r = chromium(tmp_path, "--window-size=1000,1400", "--virtual-time-budget=4000", f"--screenshot={shot}", page.as_uri())
    assert shot.exists(), r.stderr[-2000:]
    img = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    assert img.shape == (1400, 1000, 3)
    assert img.std() > 20 and len(np.unique(img.reshape(-1, 3), axis=0)) > 200, "a blank page"
    magenta = (np.abs(img - np.array(MAGENTA)).sum(-1) < 60).sum()
    assert magenta > 800, f"the video's poster (or first frame) is not on the page ({magenta} magenta pixels)"

    text = page.read_text()
    assert "reranked-of-4" in text and 'href="#video-0"' in text and "0123456789abcdef" in text and "<script" not in text

    # the browser decodes the MP4 the page links (a probe page next to it, the report itself has no script)
    probe = out / "probe.html"
    probe.write_text('<!DOCTYPE html><html><body><video id="v" muted preload="auto" src="videos/episode_0000.mp4"></video>'
                     '<pre id="out">pending</pre><script>const v = document.getElementById("v"), o = document.getElementById("out");'
                     'v.addEventListener("loadeddata", () => { o.textContent = "loaded " + v.videoWidth + "x" + v.videoHeight; });'
                     'v.addEventListener("error", () => { o.textContent = "error " + (v.error && v.error.code); });</script></body></html>')
    dom = chromium(tmp_path, "--virtual-time-budget=8000", "--dump-dom", probe.as_uri()).stdout
    got = re.search(r'<pre id="out">([^<]*)</pre>', dom)
    assert got and got.group(1) == "loaded 160x96", got.group(1) if got else dom[-500:]
