"""rerank-demo at its smallest (the size CI runs): it ends with the report's verdict and names each of
the report's pages once, report.html first."""

import io
import json
import subprocess
import sys

from rerank.demo import _DropLines
from rerank.headline import verdict


def test_the_demo_names_report_html_first_and_each_page_once(tmp_path):
    out = tmp_path / "demo"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "rerank.demo",
            f"out={out}",
            "collect.episodes=8",
            "train.epochs=1",
            "eval.episodes=2",
            "eval.n=[2]",
            "eval.oracle_samples=2",
            "workers=1",
            "envs_per_worker=4",
            f"hydra.run.dir={tmp_path}/h",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    lines = r.stdout.splitlines()
    named = [ln for ln in lines if ln.startswith("report: ")]
    assert named == [f"report: {out / 'eval' / 'report.html'}", f"report: {out / 'eval' / 'report.md'}"], named
    assert lines[-2:] == named, "the pages are the demo's last words"
    report = json.loads((out / "eval" / "report.json").read_text())
    assert verdict(report).text in lines, "the demo says the report's verdict"


def test_the_line_filter_drops_whole_report_lines_only():
    target = io.StringIO()
    s = _DropLines(target, "report: ")
    for part in ("arm  N\nrep", "ort: /x/report.md", "\nreported", " twice\n", "tail"):
        s.write(part)
    s.flush()
    assert target.getvalue() == "arm  N\nreported twice\ntail"


def test_train_overrides_take_a_dict_on_the_command_line():
    """`rerank-demo train.overrides={epochs: 5}` composes (a typed empty dict was a struct node that refused it)."""
    from rl.cli import compose

    assert compose("demo", ["train.overrides={epochs: 5, hidden_sizes: [8]}"]).train.overrides == {
        "epochs": 5,
        "hidden_sizes": [8],
    }
    assert compose("demo", []).train.overrides is None


def test_run_demo_takes_its_config_typed_or_as_a_mapping(tmp_path):
    """``run_demo`` takes a DemoConfig or a mapping of its fields (both reach the demo's own checks:
    here, an eval stage without a critic); an unknown key in the mapping is refused, with the valid
    keys or the close match, before anything runs."""
    import pytest

    from rl.cli import compose
    from rl.config import plain
    from rerank.config import DemoConfig
    from rerank.demo import run_demo

    out = tmp_path / "demo"
    cfg = compose("demo", ["task=reach", f"out={out}", "stages=[eval]"])
    assert isinstance(cfg, DemoConfig)
    for given in (
        cfg,
        plain(cfg),
        {"task": {"name": "reach"}, "policy": {"name": "scripted"}, "out": str(out), "stages": ["eval"]},
    ):
        with pytest.raises(FileNotFoundError, match="no critic at .*: run the train stage first"):
            run_demo(given)
    with pytest.raises(ValueError, match=r"DemoConfig: unknown key 'episodes'; the valid keys are backend, collect, "):
        run_demo({**plain(cfg), "episodes": 8})
    with pytest.raises(ValueError, match=r"unknown key 'collect.episods': did you mean 'collect.episodes'\?"):
        run_demo({**plain(cfg), "collect": {"episods": 8}})
    assert not (out / "eval").exists()
