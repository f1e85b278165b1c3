"""A dataset's decision table consolidated into one memmap, for training that streams from disk.

:meth:`EpisodeDataset.decisions() <rl.data.dataset.EpisodeDataset.decisions>` concatenates every
shard in memory: fine for evaluation of a few thousand rows, linear in the dataset for training.
:func:`decision_table` instead writes the columns training reads (:data:`TRAIN_COLUMNS`), in the
row order of ``decisions()``, into one TensorDict memmap, once per dataset::

    <root>/cache/decisions-<key>/      TensorDict memmap [N] + cache.json (key, rows, columns, sources)
    <root>/cache/.tmp-decisions-*      one being written (ignored, removed by the next build)

``key`` hashes the dataset's :attr:`~rl.data.dataset.EpisodeDataset.hash` (manifest plus committed
episode ids), the columns and :data:`CACHE_VERSION`: a dataset that gained episodes gets a new key,
so a stale table is never read; it is removed when its successor is published. The table is built
shard by shard (memory: one shard), under a temporary name renamed into place like a shard
(:mod:`rl.data.store`), so a reader sees a whole table or none.

Rows: a segment's (one dataset's) shards concatenated, then stably sorted by episode id, exactly
as ``decisions()`` orders them: shard row ``i`` of a segment whose concatenated episode column is
``e`` lands at ``offset + inv[i]``, ``inv`` the inverse of ``argsort(e, stable=True)``. A
:class:`~rl.data.dataset.UnionDataset`'s parts are segments one after another, with episode ids
``source * EPISODE_STRIDE + episode`` and a ``"source"`` column, as its ``decisions()`` has.

Reading: :func:`gather` reads only the rows asked for, with ``pread`` from the memmap files (see
:func:`read_rows` for why not through the mapping), so resident memory is what was read. Pages
written through the mapping while building count in the resident set until unmapped, so
:func:`release_pages` hands them back (they stay in the page cache) after each shard.
"""

from __future__ import annotations

import ctypes
import json
import mmap
import os
import shutil
import sys
import tempfile
import uuid
from collections.abc import Iterator, Sequence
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

#: every decision column a critic's training may read (the MC critic: observation, chunk, return,
#: success; the latent critic adds the backup's columns). ``sim_state`` and a policy's ``info``
#: are not among them: large, and no critic trains on them.
TRAIN_COLUMNS: tuple[Any, ...] = (
    keys.STATE, keys.POSE, keys.JOINTS, keys.CHUNK, keys.RETURN_TO_GO, keys.SUCCESS, keys.EPISODE, keys.VARIANT,
    keys.DECISION_T, keys.EXEC_LEN, keys.REWARD_K, keys.DONE_K, keys.NEXT_STATE, keys.NEXT_POSE, keys.NEXT_JOINTS,
)


@dataclass(frozen=True)
class Segment:
    """One dataset's shards inside a table: their episode ids get ``episode_offset`` added and,
    in a union, a ``"source"`` column holding ``source``."""

    shards: tuple[Path, ...]
    episode_offset: int = 0
    source: int | None = None


# ------------------------------------------------------------------------------ the public API
def decision_table(ds, columns: Sequence[Any] = TRAIN_COLUMNS, cache_root: str | Path | None = None) -> TensorDict:
    """The memmap-backed decision table of ``ds`` (an ``EpisodeDataset`` or ``UnionDataset``):
    the rows and values of ``ds.decisions().select(*columns)`` (the columns it has), each leaf a
    :class:`~tensordict.MemoryMappedTensor` on a file under ``cache_root`` (default
    ``<dataset>/cache``, or the system temp folder where the dataset folder is read-only).

    Raises ``ValueError`` for a dataset without committed shards."""
    segments = dataset_segments(ds)
    if not any(seg.shards for seg in segments):
        raise ValueError(f"{ds.root}: no committed shards, nothing to train on (collect episodes first)")
    cols = table_columns(segments, columns, _sources(ds))
    key = store.config_hash({"data": ds.hash, "columns": [list(_as_tuple(c)) for c in cols], "version": CACHE_VERSION})
    root = _cache_root(ds, cache_root)
    final = root / f"decisions-{key}"
    table = _open_cached(final, key)
    if table is not None:
        return table
    root.mkdir(parents=True, exist_ok=True)
    _remove_partial(root)
    tmp = root / f".tmp-decisions-{key}-{os.getpid()}-{uuid.uuid4().hex[:8]}"  # the pid: whose build it is
    rows = _build(segments, cols, tmp)
    sources = _sources(ds)
    store.write_json_atomic(tmp / CACHE_META, {"key": key, "rows": rows, "columns": [list(_as_tuple(c)) for c in cols],
                                               "sources": sources, "dataset_hash": ds.hash})
    if final.exists():  # a folder under this name that did not read back as this table: set it aside first
        aside = root / f".tmp-decisions-invalid-{uuid.uuid4().hex[:8]}"
        os.rename(final, aside)
        shutil.rmtree(aside, ignore_errors=True)
    try:
        os.rename(tmp, final)
    except OSError:  # another process published the same table meanwhile: theirs is as good
        shutil.rmtree(tmp, ignore_errors=True)
        if not final.exists():
            raise
    _remove_stale(root, final, sources)
    table = _open_cached(final, key)
    if table is None:
        raise RuntimeError(f"{final}: the decision table just written does not read back; delete the folder and retry")
    return table


def is_file_backed(td: TensorDictBase) -> bool:
    """Whether every leaf of ``td`` is a memory-mapped tensor on a file (no in-memory copy)."""
    leaves = [td.get(k) for k in td.keys(include_nested=True, leaves_only=True)]
    return bool(leaves) and all(isinstance(t, MemoryMappedTensor) and t.filename is not None for t in leaves)


def column(table: TensorDictBase, key: Any, rows: torch.Tensor | None = None) -> torch.Tensor:
    """One column of ``table`` (its ``rows``) as an in-memory tensor, reading only that column's file."""
    t = table.get(key)
    if rows is None:
        rows = torch.arange(int(t.shape[0]))
    return gather(TensorDict({"c": t}, batch_size=t.shape[:1]), rows).get("c")


def gather(table: TensorDictBase, rows: torch.Tensor) -> TensorDictBase:
    """Rows ``rows`` of ``table`` (in that order) as an in-memory TensorDict. A memory-mapped leaf
    is read with ``pread`` from its file (:func:`read_rows`), other leaves are indexed."""
    rows = rows.reshape(-1).to(torch.int64)
    out = TensorDict({}, batch_size=[rows.numel()])
    for k in table.keys(include_nested=True, leaves_only=True):
        t = table.get(k)
        if isinstance(t, MemoryMappedTensor) and t.filename is not None and t.is_contiguous():
            out.set(k, read_rows(t, rows))
        else:
            out.set(k, t[rows].as_subclass(torch.Tensor))
    return out


_FDS: dict[str, tuple[int, int]] = {}  # file name -> (open descriptor, its inode)


def _fd(filename: str) -> int:
    """A read descriptor of ``filename``, kept open: a training keeps reading its table even when a
    newer build removes it (an unlinked file lives on while open); a file replaced under the same
    name (a rebuilt table) is opened anew."""
    cached = _FDS.get(filename)
    try:
        inode = os.stat(filename).st_ino
    except FileNotFoundError:
        if cached is None:
            raise
        return cached[0]
    if cached is not None and cached[1] == inode:
        return cached[0]
    if cached is not None:
        os.close(cached[0])
    fd = os.open(filename, os.O_RDONLY)
    _FDS[filename] = (fd, os.fstat(fd).st_ino)
    return fd


def read_rows(t: MemoryMappedTensor, rows: torch.Tensor) -> torch.Tensor:
    """Rows ``rows`` of a memory-mapped tensor, read from its file with ``os.preadv``: one read per
    run of consecutive rows (rows are sorted for that and put back in order after).

    Not through the mapping: the page cache holds a file in folios of up to 2 MiB, a fault maps a
    whole folio, so a batch of random rows read through the map put ~350 MB in the resident set
    (measured on a 50k-episode table); ``pread`` copies the bytes and maps nothing."""
    n = rows.numel()
    row_shape = tuple(t.shape[1:])
    if n == 0:
        return torch.empty((0, *row_shape), dtype=t.dtype)
    size = int(t.shape[0])
    if int(rows.min()) < 0 or int(rows.max()) >= size:
        raise IndexError(f"row numbers must lie in [0, {size}) of {t.filename}")
    row_bytes = t.element_size() * max(1, int(torch.Size(row_shape).numel()))
    order = torch.argsort(rows)
    sorted_rows = rows[order]
    starts = torch.ones(n, dtype=torch.bool)
    starts[1:] = sorted_rows[1:] != sorted_rows[:-1] + 1
    first = starts.nonzero().reshape(-1)
    lengths = torch.diff(first, append=torch.tensor([n]))
    buf = bytearray(n * row_bytes)
    view = memoryview(buf)
    fd = _fd(str(t.filename))
    pos = 0
    for row, length in zip(sorted_rows[first].tolist(), lengths.tolist()):
        want = length * row_bytes
        got = os.preadv(fd, [view[pos : pos + want]], row * row_bytes)
        if got != want:
            raise OSError(f"{t.filename}: short read at row {row} ({got} of {want} bytes); the table file is truncated")
        pos += want
    data = torch.frombuffer(buf, dtype=t.dtype).view(n, *row_shape)
    out = torch.empty_like(data)
    out[order] = data
    return out


def iter_chunks(table: TensorDictBase, rows: torch.Tensor, chunk_rows: int) -> Iterator[TensorDictBase]:
    """``table``'s rows ``rows`` in consecutive in-memory chunks of ``chunk_rows``."""
    if chunk_rows < 1:
        raise ValueError(f"chunk_rows must be >= 1, got {chunk_rows}")
    for start in range(0, rows.numel(), chunk_rows):
        yield gather(table, rows[start : start + chunk_rows])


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


# ------------------------------------------------------------------------------------ helpers
_MADV_DONTNEED = 4
_LIBC = None
if sys.platform.startswith("linux"):
    try:
        _LIBC = ctypes.CDLL(None, use_errno=True)
        _LIBC.madvise.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
    except (OSError, AttributeError):
        _LIBC = None


def _as_tuple(k: Any) -> tuple[str, ...]:
    return tuple(k) if isinstance(k, tuple) else (k,)


def dataset_segments(ds) -> list[Segment]:
    """The segments of ``ds``: one per part of a union, else one."""
    parts = getattr(ds, "parts", None)
    if parts is None:
        return [Segment(tuple(ds.shards))]
    stride = type(ds).EPISODE_STRIDE
    return [Segment(tuple(p.shards), i * stride, i) for i, p in enumerate(parts)]


def _sources(ds) -> list[str]:
    parts = getattr(ds, "parts", None)
    return [str(Path(p.root).resolve()) for p in (parts if parts is not None else [ds])]


def _spec(td: TensorDictBase) -> dict[tuple[str, ...], tuple[tuple[int, ...], torch.dtype]]:
    return {_as_tuple(k): (tuple(td.get(k).shape[1:]), td.get(k).dtype) for k in td.keys(include_nested=True, leaves_only=True)}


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
    wanted_keys = {_as_tuple(k) for k in wanted}
    shared, dropped = shared_columns([{k: v for k, v in s.items() if k in wanted_keys} for s in specs], names)
    cols = [k for k in wanted if _as_tuple(k) in shared]
    if keys.EPISODE not in cols and _as_tuple(keys.EPISODE) not in dropped:
        raise ValueError(f"the decision tables lack the {keys.EPISODE!r} column that whole-episode splits need")
    needed = {k: why for k, why in dropped.items() if k in {_as_tuple(c) for c in CRITIC_NEEDS}}
    if needed:
        raise ValueError("these datasets cannot train one critic: "
                         + "; ".join(f"column {'.'.join(k)!r} {why}" for k, why in needed.items())
                         + "; train on datasets that all hold it")
    if dropped:
        warn_dropped(dropped, "decisions")
    if segments[0].source is not None:
        cols.append(keys.SOURCE)
    return cols


def _cache_root(ds, cache_root: str | Path | None) -> Path:
    if cache_root is not None:
        return Path(cache_root)
    root = Path(ds.root)
    cache = root / CACHE
    if os.access(cache if cache.exists() else root, os.W_OK):
        return cache
    # a read-only dataset (a shared copy): the table goes to the temp folder, keyed alike
    return Path(tempfile.gettempdir()) / "chunk-rerank-cache"


def _open_cached(folder: Path, key: str) -> TensorDict | None:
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


def _remove_partial(root: Path) -> None:
    """Remove tables left half-written by a killed build: those whose builder (the pid in the
    name) is gone; a build still running in another process is left alone."""
    for p in root.glob(".tmp-decisions-*"):
        parts = p.name.split("-")
        pid = int(parts[-2]) if len(parts) >= 2 and parts[-2].isdigit() else None
        if pid is not None and pid != os.getpid() and _alive(pid):
            continue
        shutil.rmtree(p, ignore_errors=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, another user's
        return True
    return True


def _remove_stale(root: Path, keep: Path, sources: list[str]) -> None:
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


def _build(segments: Sequence[Segment], cols: Sequence[Any], tmp: Path) -> int:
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
