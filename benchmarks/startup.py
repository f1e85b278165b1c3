"""Start-up time of the commands' front door: ``--help``, a config error and ``--cfg job``, next to
``python -c "import torch"`` (what any command that does work pays at least). Prints JSON.

    python benchmarks/startup.py               # 3 runs of each, medians and ratios to import torch
    python benchmarks/startup.py --repeats 5

Each figure is the median wall time of ``--repeats`` subprocess runs from a temporary folder
(so no ``outputs/`` lands in the tree and no local file shadows a package); the probes run
interleaved, one round of all of them after another, so a machine whose load drifts slows
every probe alike. ``ratio`` is each median over the ``import torch`` median.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _command(name: str) -> list[str]:
    """The console script ``name`` next to this interpreter (the venv's ``bin/``), else on PATH."""
    here = Path(sys.executable).with_name(name)
    found = str(here) if here.exists() else shutil.which(name)
    if found is None:
        raise FileNotFoundError(f"console script {name!r} not found next to {sys.executable} or on PATH: pip install -e .")
    return [found]


def probes() -> dict[str, list[str]]:
    """What is timed: label -> argv. The config error is a misspelt key (``episods``)."""
    collect = _command("rerank-collect")
    return {
        "rerank-collect --help": [*collect, "--help"],
        "rerank-collect episods=3": [*collect, "episods=3"],
        "rerank-collect --cfg job": [*collect, "--cfg", "job"],
        'python -c "import torch"': [sys.executable, "-c", "import torch"],
    }


def time_once(argv: list[str], cwd: str) -> tuple[float, int]:
    """Wall seconds of one run and its exit status (output discarded)."""
    start = time.perf_counter()
    r = subprocess.run(argv, cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=600)
    return time.perf_counter() - start, r.returncode


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    if args.repeats < 1:
        parser.error("--repeats must be >= 1")
    todo = probes()
    times: dict[str, list[float]] = {label: [] for label in todo}
    codes: dict[str, int] = {}
    with tempfile.TemporaryDirectory(prefix="rerank-startup-") as cwd:
        for _ in range(args.repeats):
            for label, argv in todo.items():
                seconds, codes[label] = time_once(argv, cwd)
                times[label].append(seconds)
    torch_s = statistics.median(times['python -c "import torch"'])
    out = {
        "repeats": args.repeats,
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
        "probes": {
            label: {
                "median_s": round(statistics.median(t), 3),
                "runs_s": [round(x, 3) for x in t],
                "ratio_to_import_torch": round(statistics.median(t) / torch_s, 3),
                "exit_code": codes[label],
            }
            for label, t in times.items()
        },
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
