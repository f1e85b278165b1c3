"""rl/dik_check.py: the ``rerank-dik-check`` command, run as a real subprocess."""

import json
import subprocess
import sys
from importlib.metadata import entry_points
from pathlib import Path

import pytest

from rl import dik_check

REPO = Path(__file__).resolve().parents[2]
STATS = ("median", "p95", "p99", "p999", "max")


def test_dik_check_meets_the_round_trip_figures(tmp_path):
    out = tmp_path / "figures" / "dik.json"
    run = subprocess.run(
        [sys.executable, "-m", "rl.dik_check", "--samples", "2000", "--json", str(out)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 0, run.stderr
    assert "FK/DIK round trip: 2000 samples" in run.stdout
    report = json.loads(out.read_text())
    assert report["samples"] == 2000 and report["source"] == "random"
    for key in ("position_m", "orientation_deg"):
        assert set(STATS) <= set(report[key])
        values = [report[key][s] for s in STATS]
        assert values == sorted(values) and all(v >= 0 for v in values)
    assert report["nan_count"] == 0
    assert report["targets_per_s"] > 0
    pos, rot = report["position_m"], report["orientation_deg"]
    assert pos["median"] <= 1e-4 and pos["p99"] <= 1e-3
    assert rot["median"] <= 0.05 and rot["p99"] <= 0.5


def test_zero_samples_exits_nonzero_with_a_message(capsys):
    with pytest.raises(SystemExit) as exit_info:
        dik_check.main(["--samples", "0"])
    assert exit_info.value.code != 0
    assert "--samples must be >= 1" in capsys.readouterr().err


def test_console_script_points_at_main():
    (script,) = [e for e in entry_points(group="console_scripts") if e.name == "rerank-dik-check"]
    assert script.value == "rl.dik_check:main"
