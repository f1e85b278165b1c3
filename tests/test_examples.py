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


def test_the_readme_quickstart_is_examples_quickstart_py():
    readme = (ROOT / "README.md").read_text()
    section = readme.split("## Python quickstart", 1)[1]
    block = re.search(r"```python\n(.*?)```", section, flags=re.S).group(1)
    assert block == (ROOT / "examples" / "quickstart.py").read_text(), "README's quickstart block differs from examples/quickstart.py"


def test_quickstart_runs_at_toy_sizes(tmp_path):
    """Collect, train, wrap, loop: from a fresh folder, as `python examples/quickstart.py EPISODES EPOCHS STARTS`."""
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "quickstart.py"), "24", "1", "4"], cwd=tmp_path,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    m = re.search(r"base success (\d\.\d\d), reranked-of-16 success (\d\.\d\d) on 4 unseen starts", r.stdout)
    assert m and all(0.0 <= float(x) <= 1.0 for x in m.groups()), r.stdout
    assert (tmp_path / "data" / "quickstart" / "manifest.json").exists() and (tmp_path / "runs" / "quickstart_mc" / "critic.pt").exists()
