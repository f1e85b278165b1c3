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
(:mod:`rl.data.store`), so a reader sees a whole table or none (the build and the cache folder's
housekeeping: :mod:`rl.data.table_build`).

Rows: a segment's (one dataset's) shards concatenated, then stably sorted by episode id, exactly
as ``decisions()`` orders them: shard row ``i`` of a segment whose concatenated episode column is
``e`` lands at ``offset + inv[i]``, ``inv`` the inverse of ``argsort(e, stable=True)``. A
:class:`~rl.data.dataset.UnionDataset`'s parts are segments one after another, with episode ids
``source * EPISODE_STRIDE + episode`` and a ``"source"`` column, as its ``decisions()`` has.

Reading: :func:`gather` reads only the rows asked for, with ``pread`` from the memmap files (see
:func:`read_rows` for why not through the mapping), so resident memory is what was read. Pages
written through the mapping while building count in the resident set until unmapped, so
:func:`~rl.data.table_build.release_pages` hands them back (they stay in the page cache) after each shard.
"""

from __future__ import annotations

import os
import shutil
import uuid
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import torch
from tensordict import MemoryMappedTensor, TensorDict, TensorDictBase

from rl import keys
from rl.data import store
from rl.data.table_build import (
    CACHE_META,
    CACHE_VERSION,
    as_tuple,
    build,
    cache_folder,
    dataset_segments,
    open_cached,
    remove_partial,
    remove_stale,
    source_roots,
    table_columns,
)

#: every decision column a critic's training may read (the MC critic: observation, chunk, return,
#: success; the latent critic adds the backup's columns). ``sim_state`` and a policy's ``info``
#: are not among them: large, and no critic trains on them.
TRAIN_COLUMNS: tuple[Any, ...] = (
    keys.STATE,
    keys.POSE,
    keys.JOINTS,
    keys.CHUNK,
    keys.RETURN_TO_GO,
    keys.SUCCESS,
    keys.EPISODE,
    keys.VARIANT,
    keys.DECISION_T,
    keys.EXEC_LEN,
    keys.REWARD_K,
    keys.DONE_K,
    keys.NEXT_STATE,
    keys.NEXT_POSE,
    keys.NEXT_JOINTS,
)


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
    cols = table_columns(segments, columns, source_roots(ds))
    key = store.config_hash({"data": ds.hash, "columns": [list(as_tuple(c)) for c in cols], "version": CACHE_VERSION})
    root = cache_folder(ds, cache_root)
    final = root / f"decisions-{key}"
    table = open_cached(final, key)
    if table is not None:
        return table
    root.mkdir(parents=True, exist_ok=True)
    remove_partial(root)
    tmp = root / f".tmp-decisions-{key}-{os.getpid()}-{uuid.uuid4().hex[:8]}"  # the pid: whose build it is
    rows = build(segments, cols, tmp)
    sources = source_roots(ds)
    store.write_json_atomic(
        tmp / CACHE_META,
        {"key": key, "rows": rows, "columns": [list(as_tuple(c)) for c in cols], "sources": sources, "dataset_hash": ds.hash},
    )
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
    remove_stale(root, final, sources)
    table = open_cached(final, key)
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
