"""Refresh ``docs/example_report/`` and ``docs/report_screenshot.png`` from a real ``rerank-eval`` run.

    python tools/example_report.py RUN [--root DIR] [--docs docs]

``RUN`` is an evaluation's run folder (its ``report.json`` and ``report.html``). The example report is
written again from ``RUN/report.json`` by :func:`rerank.report.write_report` (report.md, report.html,
the plots, and report.json itself) without the episode videos, so the folder stays small and every
link in it resolves; paths under ``--root`` (the folder the run was made in) are written relative to
it. The screenshot is the head of ``RUN/report.html`` (the headline, the plot, the first table) in
headless Chromium (Debian's ``chromium``, as tests/rerank/test_html_report.py drives it).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rerank.report import write_report  # noqa: E402  (after the path: runnable from a checkout)

MAX_BYTES = 500_000  # every file this writes into docs/ stays under this
SHOT_SIZE = (1280, 1150)  # the window: the headline, the plot beside it and the arms table below


def _relative(text: str, root: Path | None) -> str:
    """``text`` with ``root/`` cut from every path under it (a report read in another checkout)."""
    return text if root is None else text.replace(str(root.resolve()) + "/", "")


def example_report(run: Path, dest: Path, root: Path | None = None) -> list[Path]:
    """Write ``run``'s report into ``dest`` without its videos (its old files removed first)."""
    source = run / "report.json"
    if not source.is_file():
        raise FileNotFoundError(f"{source} does not exist: pass an evaluation's run folder (rerank-eval out=...)")
    report = json.loads(_relative(source.read_text(encoding="utf-8"), root))
    report.pop("videos", None)  # MP4s and GIFs stay in the run folder: docs/ keeps small files (the config still says videos=K)
    dest.mkdir(parents=True, exist_ok=True)
    for old in [*dest.glob("*.png"), *dest.glob("report.*")]:  # a plot this run does not draw must not linger
        old.unlink()
    paths = write_report(report, dest)
    (dest / "report.json").write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
    return paths + [dest / "report.json"]


def screenshot(page: Path, out: Path, size: tuple[int, int] = SHOT_SIZE) -> Path:
    """The top ``size`` of ``page`` as Chromium renders it, saved as ``out`` (palette PNG if the full one is too big)."""
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        raise FileNotFoundError("no chromium on PATH: apt-get install -y chromium")
    with tempfile.TemporaryDirectory() as tmp:
        shot = Path(tmp) / "shot.png"
        cmd = [
            chromium,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--hide-scrollbars",
            f"--user-data-dir={tmp}/profile",
            f"--window-size={size[0]},{size[1]}",
            "--virtual-time-budget=5000",
            f"--screenshot={shot}",
            page.resolve().as_uri(),
        ]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
        if not shot.exists():
            raise RuntimeError(f"chromium wrote no screenshot: {r.stderr[-1500:]}")
        img = Image.open(shot).convert("RGB")
        img.save(out, optimize=True)
        if out.stat().st_size > MAX_BYTES:  # a page of flat colours loses nothing visible in 256 colours
            img.quantize(colors=256, method=Image.Quantize.MEDIANCUT).save(out, optimize=True)
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="the rerank-eval run folder")
    ap.add_argument("--root", type=Path, default=None, help="write paths under this folder relative to it")
    ap.add_argument("--docs", type=Path, default=ROOT / "docs", help="the docs folder (default: this checkout's)")
    args = ap.parse_args(argv)
    written = example_report(args.run, args.docs / "example_report", args.root)
    written.append(screenshot(args.run / "report.html", args.docs / "report_screenshot.png"))
    for p in written:
        size = p.stat().st_size
        print(f"{p} ({size / 1000:.0f} kB)")
        if size > MAX_BYTES:
            raise SystemExit(f"{p} is {size} bytes, over {MAX_BYTES}: keep docs/ small")


if __name__ == "__main__":
    main()
