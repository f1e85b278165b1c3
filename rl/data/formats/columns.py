"""TensorDict tables as Arrow columns and back, bit for bit.

Every format here stores a table as named columns: LeRobot's frame parquet files, Minari's
per-episode arrays, and our side tables. A column holds one leaf of a TensorDict of batch
``[N]``: ``[N]`` values as a plain Arrow column, ``[N, ...]`` values as a fixed-size list of the
row's flattened values. The row shape and dtype travel in a :class:`ColumnSpec` (the side file
stores them), since Arrow's fixed-size list has one length, not a shape. Values are never cast:
float32 stays float32, so a round trip returns the same bits.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import torch
from tensordict import TensorDict

Key = tuple[str, ...]


def as_key(key: str | Iterable[str]) -> Key:
    return (key,) if isinstance(key, str) else tuple(key)


def leaves(td: TensorDict) -> list[tuple[Key, torch.Tensor]]:
    """Every leaf of ``td`` with its key as a tuple, in the table's order."""
    return [(as_key(k), v) for k, v in td.items(include_nested=True, leaves_only=True)]


def column_name(key: Key) -> str:
    """The column a key is stored under: its parts joined with dots (``("next", "reward")`` -> ``next.reward``)."""
    return ".".join(key)


@dataclass(frozen=True)
class ColumnSpec:
    """Where a TensorDict leaf is stored and how to rebuild it: key, column, numpy dtype, row shape."""

    key: Key
    column: str
    dtype: str
    shape: tuple[int, ...]

    @classmethod
    def of(cls, key: Key, value: torch.Tensor, column: str | None = None) -> "ColumnSpec":
        return cls(key, column or column_name(key), str(value.numpy().dtype), tuple(value.shape[1:]))

    def to_dict(self) -> dict:
        return {"key": list(self.key), "column": self.column, "dtype": self.dtype, "shape": list(self.shape)}

    @classmethod
    def from_dict(cls, d: dict) -> "ColumnSpec":
        return cls(tuple(d["key"]), str(d["column"]), str(d["dtype"]), tuple(int(s) for s in d["shape"]))


def to_arrow(values: np.ndarray | torch.Tensor) -> pa.Array:
    """``[N]`` -> a plain column; ``[N, ...]`` -> a fixed-size list of each row's flattened values."""
    x = values.numpy() if isinstance(values, torch.Tensor) else np.asarray(values)
    if x.ndim == 1:
        return pa.array(x)
    flat = np.ascontiguousarray(x).reshape(x.shape[0], -1)
    return pa.FixedSizeListArray.from_arrays(pa.array(flat.reshape(-1)), flat.shape[1])


def from_arrow(col: pa.Array | pa.ChunkedArray, dtype: str | np.dtype | None, shape: tuple[int, ...]) -> np.ndarray:
    """The ``[N, *shape]`` array of ``dtype`` (``None``: as stored) held in ``col`` (plain,
    fixed-size or variable lists, nested lists: any layout whose flattened values are the rows'
    values in order)."""
    arr = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    n = len(arr)
    while pa.types.is_list(arr.type) or pa.types.is_fixed_size_list(arr.type) or pa.types.is_large_list(arr.type):
        arr = arr.flatten()  # flatten() honours slices and offsets, .values does not
    values = arr.to_numpy(zero_copy_only=False)
    size = int(np.prod(shape)) if shape else 1
    if values.shape[0] != n * size:
        raise ValueError(f"column of {n} rows holds {values.shape[0]} values, expected {size} per row (shape {list(shape)})")
    if dtype is not None:
        values = values.astype(np.dtype(dtype), copy=False)
    # Arrow's zero-copy views are read-only: torch.from_numpy needs a writable array
    return np.require(values.reshape(n, *shape), requirements=["C", "W"])


def table_of(td: TensorDict, specs: list[ColumnSpec]) -> pa.Table:
    """An Arrow table of the leaves of ``td`` that ``specs`` name, under their columns."""
    return pa.table({s.column: to_arrow(td.get(s.key)) for s in specs})


def tensordict_of(table: pa.Table, specs: list[ColumnSpec]) -> TensorDict:
    """The TensorDict of batch ``[len(table)]`` that :func:`table_of` stored."""
    td = TensorDict({}, batch_size=[table.num_rows])
    for s in specs:
        td.set(s.key, torch.from_numpy(from_arrow(table.column(s.column), s.dtype, s.shape)))
    return td


def same_leaf(a: torch.Tensor, b: torch.Tensor) -> bool:
    """Same dtype, shape and bits (NaNs compare equal to themselves, 0.0 differs from -0.0)."""
    if a.dtype != b.dtype or a.shape != b.shape:
        return False
    return np.ascontiguousarray(a.numpy()).tobytes() == np.ascontiguousarray(b.numpy()).tobytes()


def differing_keys(original: TensorDict, rebuilt: TensorDict) -> list[Key]:
    """The leaves of ``original`` that ``rebuilt`` lacks or holds with other dtype, shape or bits."""
    have = {k: v for k, v in leaves(rebuilt)}
    return [k for k, v in leaves(original) if k not in have or not same_leaf(v, have[k])]


def select_like(td: TensorDict, specs: list[ColumnSpec]) -> TensorDict:
    """``td`` reduced to the leaves ``specs`` name, in their order (what the original table held)."""
    out = TensorDict({}, batch_size=td.batch_size)
    for s in specs:
        out.set(s.key, td.get(s.key))
    return out
