"""Export and import speed and on-disk size of LeRobot v3.0 and Minari datasets; prints one JSON object.

For a dataset folder (or its first ``--episodes`` episodes, copied to a scratch folder first and
not timed), for each format: ``rerank-export``'s work (:func:`rl.data.formats.export_dataset`)
and ``rerank-import``'s (:func:`rl.data.formats.import_dataset`) wall time, the size on disk of
what was written (the format's own files and the chunk-rerank side file apart), and whether the
import gave back the same step and decision tables bit for bit. One process, one torch thread.

    rerank-collect task=lift_cube policy=scripted episodes=1000 workers=2 out=/tmp/lift1000 seed=0 progress=false
    python benchmarks/export_speed.py --dataset /tmp/lift1000
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import torch

from rl import keys
from rl.data.dataset import EpisodeDataset
from rl.data.formats import export_dataset, import_dataset
from rl.data.formats.columns import differing_keys
from rl.data.formats.importing import write_dataset
from rl.data.formats.side import SIDE_DIR, SIDE_JSON


def _mb(paths) -> float:
    total = 0
    for p in paths:
        p = Path(p)
        total += (
            sum(f.stat().st_size for f in p.rglob("*") if f.is_file()) if p.is_dir() else (p.stat().st_size if p.exists() else 0)
        )
    return round(total / 1e6, 2)


def _subset(ds: EpisodeDataset, episodes: int, out: Path) -> EpisodeDataset:
    keep = torch.tensor(ds.episode_ids()[:episodes])
    steps, dec = ds.steps(), ds.decisions()
    steps, dec = steps[torch.isin(steps.get(keys.EPISODE), keep)], dec[torch.isin(dec.get(keys.EPISODE), keep)]
    n_success = int(sum(bool(steps.get(keys.SUCCESS_NEXT)[steps.get(keys.EPISODE) == e].any()) for e in keep.tolist()))
    manifest = {**ds.manifest, "episodes": len(keep), "env_steps": int(steps.shape[0]), "success_rate": n_success / len(keep)}
    return EpisodeDataset.open(write_dataset(out, steps, dec, manifest))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True, help="a dataset folder (rerank-collect's out=)")
    ap.add_argument("--episodes", type=int, default=None, help="export only its first N episodes")
    ap.add_argument("--scratch", default=None, help="where to write (default: a temporary folder, removed after)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    scratch = Path(args.scratch or tempfile.mkdtemp(prefix="export_speed-"))
    scratch.mkdir(parents=True, exist_ok=True)
    try:
        ds = EpisodeDataset.open(args.dataset)
        if args.episodes is not None and args.episodes < ds.num_episodes:
            ds = _subset(ds, args.episodes, scratch / "subset")
        result = {
            "dataset": str(Path(args.dataset).resolve()),
            "task": ds.task,
            "episodes": ds.num_episodes,
            "frames": int(ds.steps().shape[0]),
            "decisions": int(ds.decisions().shape[0]),
            "project_dataset_mb": _mb([p for p in ds.root.iterdir()]),
            "formats": {},
        }
        os.environ["MINARI_DATASETS_PATH"] = str(scratch / "minari")
        for fmt in ("lerobot", "minari"):
            out = scratch / "lerobot" if fmt == "lerobot" else scratch / "minari"
            t0 = time.perf_counter()
            summary = export_dataset({"dataset": str(ds.root), "format": fmt, "out": str(out)})
            t_export = time.perf_counter() - t0
            written = Path(summary["out"])
            side_dir = written / "meta" if fmt == "lerobot" else written
            side_mb = _mb([side_dir / SIDE_JSON, side_dir / SIDE_DIR])
            t0 = time.perf_counter()
            back = EpisodeDataset.open(import_dataset({"format": fmt, "path": str(written), "out": str(scratch / f"back_{fmt}")}))
            t_import = time.perf_counter() - t0
            same = all(not differing_keys(getattr(ds, t)(), getattr(back, t)()) for t in ("steps", "decisions"))
            result["formats"][fmt] = {
                "export_s": round(t_export, 2),
                "import_s": round(t_import, 2),
                "size_mb": _mb([written]),
                "format_files_mb": round(_mb([written]) - side_mb, 2),
                "side_file_mb": side_mb,
                "round_trip_identical": same,
            }
            shutil.rmtree(scratch / f"back_{fmt}")
        print(json.dumps(result, indent=2))
    finally:
        if args.scratch is None:
            shutil.rmtree(scratch, ignore_errors=True)


if __name__ == "__main__":
    main()
