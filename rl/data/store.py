"""The episode dataset on disk: whole episodes committed atomically as memmap shards.

Layout of a dataset folder::

    manifest.json              schema version, task, variants, policy, gamma, chunk length, ...
    shards/<name>/steps/       TensorDict memmap, one row per control step
    shards/<name>/decisions/   TensorDict memmap, one row per chunk decision
    shards/<name>/meta.json    episode ids, successes and step count of the shard
    shards/.tmp-*              a shard being written (ignored by readers, removed on resume)

A shard is written under a temporary name and renamed into place, and a rename is atomic on
POSIX, so a reader sees whole shards or nothing: a collection killed at any moment leaves a
readable dataset of whole episodes, and a resumed one collects only the episode ids missing.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import uuid
from pathlib import Path

import torch
from tensordict import TensorDict

from rl import interrupts

SCHEMA_VERSION = 1
SHARDS = "shards"
MANIFEST = "manifest.json"


def write_json_atomic(path: Path, obj) -> None:
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")
    with interrupts.deferred():  # an interrupted command leaves no stray temporary file
        tmp.write_text(json.dumps(obj, indent=2, sort_keys=True, default=str))
        os.replace(tmp, path)


def commit_shard(root: Path, name: str, steps: TensorDict, decisions: TensorDict, meta: dict) -> Path:
    """Write one shard of whole episodes and publish it with an atomic rename (an interrupt,
    :mod:`rl.interrupts`, waits for the rename: an interrupted command keeps the shard it was writing)."""
    with interrupts.deferred():
        return publish_shard(root, stage_shard(root, name, steps, decisions, meta), name)


def stage_shard(root: Path, name: str, steps: TensorDict, decisions: TensorDict, meta: dict) -> Path:
    """Write one shard under a temporary name (readers ignore it, :func:`clean_partial_shards`
    removes it) and return its path, for :func:`publish_shard` to publish; a Ray worker on a
    shared filesystem stages, its driver publishes (so a worker it no longer owns publishes nothing)."""
    shards = Path(root) / SHARDS
    shards.mkdir(parents=True, exist_ok=True)
    tmp = shards / f".tmp-{name}-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    steps.memmap(tmp / "steps")
    decisions.memmap(tmp / "decisions")
    (tmp / "meta.json").write_text(json.dumps(meta))
    return tmp


def publish_shard(root: Path, staged: Path, name: str) -> Path:
    """Rename a staged shard into place (atomic on POSIX): readers see all of it or none."""
    final = Path(root) / SHARDS / name
    if final.exists():
        shutil.rmtree(staged)
        raise FileExistsError(f"shard {final} already exists; shard names must be unique")
    os.rename(staged, final)
    return final


def clean_partial_shards(root: Path) -> int:
    """Remove shards left half-written by a killed writer; returns how many."""
    shards = Path(root) / SHARDS
    if not shards.exists():
        return 0
    stale = [p for p in shards.iterdir() if p.name.startswith(".tmp-")]
    for p in stale:
        shutil.rmtree(p, ignore_errors=True)
    return len(stale)


def committed_shards(root: Path) -> list[Path]:
    shards = Path(root) / SHARDS
    if not shards.exists():
        return []
    return sorted(p for p in shards.iterdir() if not p.name.startswith(".") and (p / "meta.json").exists())


def read_meta(shard: Path) -> dict:
    return json.loads((shard / "meta.json").read_text())


def config_hash(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def load_table(shard: Path, table: str) -> TensorDict:
    return TensorDict.load_memmap(shard / table)


def cat_tables(tables: list[TensorDict]) -> TensorDict:
    if not tables:
        return TensorDict({}, batch_size=[0])
    return torch.cat([t.to_tensordict() for t in tables], 0)
