"""The API reference builds from the docstrings (``python tools/build_api_docs.py``)."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_api_reference_builds_with_a_page_per_module(tmp_path):
    r = subprocess.run(
        [sys.executable, str(ROOT / "tools" / "build_api_docs.py"), "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    for page in ("index.html", "rl.html", "rerank.html", "rerank/policy.html", "rl/critics/mc.html"):
        assert (tmp_path / page).stat().st_size > 500, page
    policy = (tmp_path / "rerank" / "policy.html").read_text()
    assert "RerankedPolicy" in policy and "common random numbers" in policy  # the docstring itself, rendered
