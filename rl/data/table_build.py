"""How :func:`rl.data.table.decision_table` builds and caches a dataset's decision table: the
segments (one per dataset of a union) and the columns they share, the cache folder (where, whether a
published table is whole and current, what a killed build or an older version left), and the
build itself, shard by shard into memmap files whose written pages are handed back after each shard
(:func:`release_pages`).
"""

from __future__ import annotations

import ctypes
import json
import mmap
import os
import shutil
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict import MemoryMappedTensor, TensorDict, TensorDictBase

from rl import keys
from rl.data import store
from rl.data.dataset import shared_columns, warn_dropped

CACHE = "cache"
CACHE_VERSION = 1
CACHE_META = "cache.json"


@dataclass(frozen=True)
class Segment:
    """One dataset's shards inside a table: their episode ids get ``episode_offset`` added and,
    in a union, a ``"source"`` column holding ``source``."""

    shards: tuple[Path, ...]
    episode_offset: int = 0
    source: int | None = None


_MADV_DONTNEED = 4
_LIBC = None
if sys.platform.startswith("linux"):
    try:
        _LIBC = ctypes.CDLL(None, use_errno=True)
        _LIBC.madvise.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
    except (OSError, AttributeError):
        _LIBC = None


def release_pages(td: TensorDictBase) -> None:
    """Drop the pages of ``td``'s memory-mapped leaves from this process's resident set
    (``madvise(MADV_DONTNEED)``; Linux only, a no-op elsewhere). The data is untouched: the
    mappings are of files (shared ones flush to their file, read-only private ones were never
    written), and the next read faults the pages back in from the page cache."""
    if _LIBC is None:
        return
    for k in td.keys(include_nested=True, leaves_only=True):
        t = td.get(k)
        if not isinstance(t, MemoryMappedTensor) or t.filename is None:
            continue
        storage = t.untyped_storage()
        ptr, size = storage.data_ptr(), storage.nbytes()
        if size and ptr % mmap.PAGESIZE == 0:  # the start of a mapping; anything else is not ours to drop
            _LIBC.madvise(ctypes.c_void_p(ptr), ctypes.c_size_t(size), _MADV_DONTNEED)


def as_tuple(k: Any) -> tuple[str, ...]:
    """A TensorDict key as a tuple (a plain string key as a 1-tuple)."""
    return tuple(k) if isinstance(k, tuple) else (k,)


def dataset_segments(ds) -> list[Segment]:
    """The segments of ``ds``: one per part of a union, else one."""
    parts = getattr(ds, "parts", None)
    if parts is None:
        return [Segment(tuple(ds.shards))]
    stride = type(ds).EPISODE_STRIDE
    return [Segment(tuple(p.shards), i * stride, i) for i, p in enumerate(parts)]


def source_roots(ds) -> list[str]:
    """The resolved folders of the datasets in ``ds`` (a union's parts, in order): whose tables a cache folder holds."""
    parts = getattr(ds, "parts", None)
    return [str(Path(p.root).resolve()) for p in (parts if parts is not None else [ds])]


def _spec(td: TensorDictBase) -> dict[tuple[str, ...], tuple[tuple[int, ...], torch.dtype]]:
    """Each leaf's row shape and dtype, by key."""
    return {as_tuple(k): (tuple(td.get(k).shape[1:]), td.get(k).dtype) for k in td.keys(include_nested=True, leaves_only=True)}


#: the columns every critic trains on: a union in which a part lacks one is refused, not trained without it
CRITIC_NEEDS: tuple[Any, ...] = (keys.STATE, keys.CHUNK, keys.RETURN_TO_GO, keys.EPISODE)


def table_columns(segments: Sequence[Segment], wanted: Sequence[Any], names: Sequence[str] | None = None) -> list[Any]:
    """The wanted columns every segment has with one row shape and dtype (as a union's
    ``decisions()`` keeps), plus ``"source"`` for a union; read from each segment's first shard.
    A wanted column some segments lack (or hold with another shape) is left out with a
    :class:`~rl.data.dataset.UnionColumnsWarning` naming it and those segments (``names``); one
    of :data:`CRITIC_NEEDS` is a ``ValueError`` instead."""
    present = [seg for seg in segments if seg.shards]
    specs = [_spec(store.load_table(seg.shards[0], "decisions")) for seg in present]
    names = list(names) if names is not None else [f"part {seg.source if seg.source is not None else 0}" for seg in segments]
    names = [n for seg, n in zip(segments, names) if seg.shards]
    wanted_keys = {as_tuple(k) for k in wanted}
    shared, dropped = shared_columns([{k: v for k, v in s.items() if k in wanted_keys} for s in specs], names)
    cols = [k for k in wanted if as_tuple(k) in shared]
    if keys.EPISODE not in cols and as_tuple(keys.EPISODE) not in dropped:
        raise ValueError(f"the decision tables lack the {keys.EPISODE!r} column that whole-episode splits need")
    needed = {k: why for k, why in dropped.items() if k in {as_tuple(c) for c in CRITIC_NEEDS}}
    if needed:
        raise ValueError(
            "these datasets cannot train one critic: "
            + "; ".join(f"column {'.'.join(k)!r} {why}" for k, why in needed.items())
            + "; train on datasets that all hold it"
        )
    if dropped:
        warn_dropped(dropped, "decisions")
    if segments[0].source is not None:
        cols.append(keys.SOURCE)
    return cols


def cache_folder(ds, cache_root: str | Path | None) -> Path:
    """Where ``ds``'s tables go: ``cache_root``, else ``<dataset>/cache``, else (a read-only dataset) the temp folder."""
    if cache_root is not None:
        return Path(cache_root)
    root = Path(ds.root)
    cache = root / CACHE
    if os.access(cache if cache.exists() else root, os.W_OK):
        return cache
    # a read-only dataset (a shared copy): the table goes to the temp folder, keyed alike
    return Path(tempfile.gettempdir()) / "chunk-rerank-cache"


def open_cached(folder: Path, key: str) -> TensorDict | None:
    """The published table in ``folder`` if it is whole and of ``key``, else ``None``."""
    meta_path = folder / CACHE_META
    if not meta_path.exists():
        return None
    try:
        meta = json.loads(meta_path.read_text())
        table = TensorDict.load_memmap(folder)
    except (OSError, ValueError, KeyError, RuntimeError):
        return None
    if meta.get("key") != key or table.batch_size != torch.Size([int(meta.get("rows", -1))]):
        return None
    return table


def remove_partial(root: Path) -> None:
    """Remove tables left half-written by a killed build: those whose builder (the pid in the
    name) is gone; a build still running in another process is left alone."""
    for p in root.glob(".tmp-decisions-*"):
        parts = p.name.split("-")
        pid = int(parts[-2]) if len(parts) >= 2 and parts[-2].isdigit() else None
        if pid is not None and pid != os.getpid() and _alive(pid):
            continue
        shutil.rmtree(p, ignore_errors=True)


def _alive(pid: int) -> bool:
    """Whether process ``pid`` exists (whoever owns it)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, another user's
        return True
    return True


def remove_stale(root: Path, keep: Path, sources: list[str]) -> None:
    """Tables of the same dataset(s) under an older key: never read again (their key is gone)."""
    for p in root.glob("decisions-*"):
        if p == keep:
            continue
        try:
            if json.loads((p / CACHE_META).read_text()).get("sources") == sources:
                shutil.rmtree(p, ignore_errors=True)
        except (OSError, ValueError):
            continue


def _segment_order(seg: Segment) -> tuple[list[int], torch.Tensor]:
    """Rows per shard and each concatenated row's destination within the segment."""
    episodes = [store.load_table(s, "decisions").get(keys.EPISODE).clone().reshape(-1) for s in seg.shards]
    sizes = [int(e.numel()) for e in episodes]
    order = torch.argsort(torch.cat(episodes), stable=True) if episodes else torch.zeros(0, dtype=torch.int64)
    inverse = torch.empty_like(order)
    inverse[order] = torch.arange(order.numel())
    return sizes, inverse


def build(segments: Sequence[Segment], cols: Sequence[Any], tmp: Path) -> int:
    """Write the table into ``tmp`` shard by shard; returns its row count."""
    orders = [_segment_order(seg) for seg in segments]
    total = sum(sum(sizes) for sizes, _ in orders)
    stored = [c for c in cols if c != keys.SOURCE]
    template = _piece(store.load_table(next(s for seg in segments for s in seg.shards), "decisions"), stored, segments[0])
    # TensorDict.memmap_like: empty files of the full size, no copy of the data in memory (torchrl's
    # LazyMemmapStorage does the same underneath but adds a cursor and logging we do not need)
    out = template[:1].expand(total).memmap_like(prefix=tmp)
    offset = 0
    for seg, (sizes, inverse) in zip(segments, orders):
        start = 0
        for shard, size in zip(seg.shards, sizes):
            if size:
                out[offset + inverse[start : start + size]] = _piece(store.load_table(shard, "decisions"), stored, seg)
                release_pages(out)
            start += size
        offset += start
    del out
    return total


def _piece(td: TensorDictBase, stored: Sequence[Any], seg: Segment) -> TensorDict:
    """A shard's rows in the table's columns, episode ids offset and source set as in a union."""
    piece = td.select(*stored).to_tensordict()
    if seg.episode_offset:
        piece.set(keys.EPISODE, piece.get(keys.EPISODE) + seg.episode_offset)
    if seg.source is not None:
        piece.set(keys.SOURCE, torch.full((piece.shape[0],), seg.source, dtype=torch.int64))
    return piece
