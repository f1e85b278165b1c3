"""Datasets in and out in the formats users hold: LeRobot v3.0 and Minari.

``rerank-export`` writes a project dataset (:class:`rl.data.dataset.EpisodeDataset`) as a
LeRobot or Minari dataset; ``rerank-import`` reads one (written here or by any other tool) into a
project dataset folder, decision rows included, so ``rerank-train-critic`` trains on it. What a
format has no place for (decision rows, simulator states, variants, ...) travels in a side file
(:mod:`rl.data.formats.side`). Modules: :mod:`~rl.data.formats.lerobot`,
:mod:`~rl.data.formats.minari` (one per format), :mod:`~rl.data.formats.columns` (tables as Arrow
columns), :mod:`~rl.data.formats.rebuild` (the project's rows from a format's frames),
:mod:`~rl.data.formats.importing` (writing the imported dataset).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from pathlib import Path
from types import ModuleType
from typing import Any

from rl.config import typed
from rl.data.formats.config import ExportConfig, ImportConfig

FORMATS = ("lerobot", "minari")


def format_module(name: str) -> ModuleType:
    """The module of format ``name`` (imported on demand: Minari pulls in its own dependencies)."""
    if name == "lerobot":
        from rl.data.formats import lerobot

        return lerobot
    if name == "minari":
        from rl.data.formats import minari

        return minari
    raise ValueError(f"unknown format {name!r}; valid formats: {', '.join(FORMATS)}")


def export_dataset(cfg: ExportConfig | Mapping[str, Any]) -> dict:
    """``rerank-export``: write ``cfg.dataset`` in ``cfg.format`` to ``cfg.out``; returns a summary.

    ``cfg``: an :class:`~rl.data.formats.config.ExportConfig`, or a mapping of its fields (the
    schema's defaults for the rest; an unknown key is a ``ValueError``)."""
    from rl.data.dataset import EpisodeDataset

    cfg = typed(ExportConfig, cfg)
    fmt = str(cfg.format)
    module = format_module(fmt)
    if fmt == "lerobot" and not cfg.out:
        raise ValueError("format=lerobot needs out=<folder to write the LeRobot dataset into>")
    ds = EpisodeDataset.open(cfg.dataset)
    t0 = time.time()
    summary = module.export(ds, cfg.out, cfg, side=bool(cfg.side_data))
    summary["seconds"] = round(time.time() - t0, 3)
    print(
        f"{fmt} dataset {summary['out']}: {summary['episodes']} episodes, {summary['frames']} frames ({summary['seconds']:.1f} s)"
    )
    if summary["side_data"]:
        print("kept in the chunk-rerank side file: the manifest, episode ids, variants, the decision rows")
    for item in summary["dropped"]:
        print(f"dropped (side_data=false): {item}")
    if "load" in summary:
        print(f"load it with: {summary['load']}")
    return summary


def import_dataset(cfg: ImportConfig | Mapping[str, Any]) -> Path:
    """``rerank-import``: read ``cfg.path`` (format ``cfg.format``) into the dataset folder ``cfg.out``.

    ``cfg``: an :class:`~rl.data.formats.config.ImportConfig`, or a mapping of its fields (the
    schema's defaults for the rest; an unknown key is a ``ValueError``)."""
    from rl.data.formats.importing import finish_import

    cfg = typed(ImportConfig, cfg)
    fmt = str(cfg.format)
    module = format_module(fmt)
    t0 = time.time()
    out, report = finish_import(module.read(str(cfg.path)), cfg)
    print(f"dataset {out}: imported from {fmt} {cfg.path} ({time.time() - t0:.1f} s)")
    for line in report.lines():
        print(f"  {line}")
    return out
