"""The examples run as a newcomer runs them (a script, from the command line), at toy sizes."""

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_minimal_rerank_runs_top_to_bottom():
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "minimal_rerank.py"), "--episodes", "40", "--eval-episodes",
                        "8", "--epochs", "3", "--n", "4"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    out = r.stdout
    for step in ("[1] collected 40 episodes", "[2] critic on", "[3] reranked policy: 4 candidates", "[4] 8 paired unseen starts"):
        assert step in out, out
    rates = re.findall(r"success (\d\.\d{3})  95% CI \[(\d\.\d{3}), (\d\.\d{3})\]", out)
    assert len(rates) == 2 and all(float(lo) <= float(p) <= float(hi) for p, lo, hi in rates), out
