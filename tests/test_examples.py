"""The examples run as a newcomer runs them (a script, from the command line), at toy sizes."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

from rerank import metrics

ROOT = Path(__file__).resolve().parents[1]


def test_minimal_rerank_runs_top_to_bottom():
    r = subprocess.run(
        [
            sys.executable,
            str(ROOT / "examples" / "minimal_rerank.py"),
            "--episodes",
            "40",
            "--eval-episodes",
            "8",
            "--epochs",
            "3",
            "--n",
            "4",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    out = r.stdout
    for step in ("[1] collected 40 episodes", "[2] critic on", "[3] reranked policy: 4 candidates", "[4] 8 paired unseen starts"):
        assert step in out, out
    collected = re.search(r"\[1\] collected 40 episodes on seen variants: base success (\d\.\d\d)", out)
    assert collected and _is_count_of(float(collected.group(1)), 40, 2), out
    critic = re.search(r"Spearman (-?\d\.\d{3}) \(ties allow at most (\d\.\d{3})\), success AUROC (\d\.\d{3}|nan)", out)
    assert critic and -1 <= float(critic.group(1)) <= float(critic.group(2)) <= 1, out
    # each arm: a success rate over the 8 paired starts, with the 95% Wilson interval of that count of 8
    rates = re.findall(r"^    (\S+) +success (\d\.\d{3})  95% CI \[(\d\.\d{3}), (\d\.\d{3})\]$", out, flags=re.M)
    assert [name for name, *_ in rates] == ["base", "reranked-of-4"], out
    for name, p, lo, hi in rates:
        k = round(float(p) * 8)
        assert _is_count_of(float(p), 8, 3), f"{name}: {p} is no count of 8 episodes"
        assert [f"{x:.3f}" for x in metrics.wilson_interval(k, 8)] == [lo, hi], f"{name}: not the Wilson interval of {k}/8"
    diff = re.search(r"difference ([+-]\d\.\d{3}), McNemar p (\S+) ", out)
    assert diff and float(diff.group(1)) == pytest.approx(float(rates[1][1]) - float(rates[0][1]), abs=1e-9), out
    assert 0.0 <= float(diff.group(2)) <= 1.0, out


def _is_count_of(rate: float, n: int, decimals: int) -> bool:
    """``rate``, printed to ``decimals`` places, is k / n for a whole k in 0..n."""
    return any(f"{k / n:.{decimals}f}" == f"{rate:.{decimals}f}" for k in range(n + 1))


def test_the_readme_quickstart_is_examples_quickstart_py():
    readme = (ROOT / "README.md").read_text()
    section = readme.split("## Python quickstart", 1)[1]
    block = re.search(r"```python\n(.*?)```", section, flags=re.S).group(1)
    assert block == (ROOT / "examples" / "quickstart.py").read_text(), (
        "README's quickstart block differs from examples/quickstart.py"
    )


def test_quickstart_runs_at_toy_sizes(tmp_path):
    """Collect, train, wrap, loop: from a fresh folder, as `python examples/quickstart.py EPISODES EPOCHS STARTS`."""
    r = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "quickstart.py"), "24", "1", "4"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    m = re.search(r"base success (\d\.\d\d), reranked-of-16 success (\d\.\d\d) on 4 unseen starts", r.stdout)
    assert m and all(0.0 <= float(x) <= 1.0 for x in m.groups()), r.stdout
    assert (tmp_path / "data" / "quickstart" / "manifest.json").exists() and (
        tmp_path / "runs" / "quickstart_mc" / "critic.pt"
    ).exists()
