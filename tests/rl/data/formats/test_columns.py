"""Tables as Arrow columns: every dtype and shape comes back with the same bits through a parquet file."""

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
from tensordict import TensorDict

from rl.data.formats.columns import ColumnSpec, differing_keys, from_arrow, leaves, same_leaf, table_of, tensordict_of


def test_every_dtype_and_shape_round_trips_through_parquet(tmp_path):
    g = torch.Generator().manual_seed(0)
    x = torch.randn(6, 3, generator=g)
    x[0, 0], x[1, 1], x[2, 2] = float("nan"), -0.0, float("inf")
    td = TensorDict(
        {
            "a": x,
            "b": torch.randn(6, 2, 4, generator=g, dtype=torch.float64),
            "c": torch.arange(6),
            "d": torch.tensor([True, False] * 3).reshape(6, 1),
            ("nested", "e"): torch.arange(6, dtype=torch.int32),
            ("nested", "f"): torch.randn(6, 1, generator=g),
        },
        batch_size=[6],
    )
    specs = [ColumnSpec.of(k, v) for k, v in leaves(td)]
    pq.write_table(table_of(td, specs), tmp_path / "t.parquet")
    back = tensordict_of(pq.read_table(tmp_path / "t.parquet"), [ColumnSpec.from_dict(s.to_dict()) for s in specs])
    assert differing_keys(td, back) == [] and [k for k, _ in leaves(back)] == [k for k, _ in leaves(td)]
    assert back.get(("nested", "e")).dtype == torch.int32 and back.get("b").shape == (6, 2, 4)


def test_lists_of_any_layout_are_read_as_rows():
    rows = [[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]]
    assert from_arrow(pa.array(rows), "float32", (2,)).tolist() == rows  # variable-size lists
    nested = pa.array([[[1, 2], [3, 4]], [[5, 6], [7, 8]]])  # list<list<int>> (an Array2D)
    assert from_arrow(nested, "int64", (2, 2)).tolist() == [[[1, 2], [3, 4]], [[5, 6], [7, 8]]]
    sliced = pa.FixedSizeListArray.from_arrays(pa.array(np.arange(8.0)), 2).slice(1, 2)
    assert from_arrow(sliced, None, (2,)).tolist() == [[2.0, 3.0], [4.0, 5.0]]
    with pytest.raises(ValueError, match="expected 3 per row"):
        from_arrow(pa.array(rows), "float32", (3,))


def test_same_leaf_compares_bits_dtype_and_shape():
    assert same_leaf(torch.tensor([float("nan")]), torch.tensor([float("nan")]))
    assert not same_leaf(torch.tensor([0.0]), torch.tensor([-0.0]))
    assert not same_leaf(torch.tensor([1.0]), torch.tensor([1.0], dtype=torch.float64))
    assert not same_leaf(torch.zeros(2, 1), torch.zeros(2))
