"""The consolidated memmap decision table (rl.data.table): the rows of ``decisions()``, on files,
cached per dataset version and rebuilt (never read stale) when the data changes."""

from __future__ import annotations

import json
import os
import sys

import pytest
import torch

from rl import keys
from rl.data import store
from rl.data.dataset import EpisodeDataset, UnionDataset, split_mask, split_table
from rl.data.table import TRAIN_COLUMNS, decision_table, gather, is_file_backed, iter_chunks
from rl.data.table_build import CACHE, release_pages
from tests.rl.synthetic_decisions import make_decisions, write_dataset


@pytest.fixture()
def dataset(tmp_path):
    return EpisodeDataset.open(write_dataset(tmp_path / "d", make_decisions(12, decisions=5, seed=1), shards=3))


def _assert_same_rows(table, reference) -> None:
    have = set(table.keys(include_nested=True, leaves_only=True))
    want = {k for k in reference.keys(include_nested=True, leaves_only=True) if k in TRAIN_COLUMNS or k == keys.SOURCE}
    assert have == want
    assert table.batch_size == reference.batch_size
    for k in have:
        assert torch.equal(table.get(k)[:], reference.get(k)), k


def test_table_holds_the_rows_of_decisions_in_their_order_on_files(dataset):
    ref = dataset.decisions()
    assert not bool((store.load_table(dataset.shards[0], "decisions").get(keys.EPISODE).diff() >= 0).all())  # shards unsorted
    table = decision_table(dataset)
    _assert_same_rows(table, ref)
    assert is_file_backed(table) and not is_file_backed(ref)
    assert bool((table.get(keys.EPISODE)[:].diff() >= 0).all())


def test_union_table_is_the_union_of_decisions(tmp_path):
    a = EpisodeDataset.open(write_dataset(tmp_path / "a", make_decisions(8, decisions=4, seed=2), shards=2))
    b = EpisodeDataset.open(write_dataset(tmp_path / "b", make_decisions(6, decisions=4, seed=3), shards=3))
    union = UnionDataset([a, b])
    table = decision_table(union)
    _assert_same_rows(table, union.decisions())
    assert set(table.get(keys.SOURCE)[:].tolist()) == {0, 1}


def test_table_is_cached_and_a_changed_dataset_gets_a_new_one(dataset, tmp_path):
    first = decision_table(dataset)
    folder = first.get(keys.EPISODE).filename.rsplit("/", 1)[0]
    again = decision_table(EpisodeDataset.open(dataset.root))
    assert again.get(keys.EPISODE).filename.rsplit("/", 1)[0] == folder  # opened, not rebuilt
    # a resumed collection adds a shard: new key, new table with the new rows, the stale one removed
    extra = make_decisions(2, decisions=5, seed=9)
    extra.set(keys.EPISODE, extra.get(keys.EPISODE) + 100)
    steps = extra.select(keys.EPISODE).clone()
    steps.set(keys.STEP, extra.get(keys.DECISION_T).clone())
    store.commit_shard(dataset.root, "w99", steps, extra, {"episodes": [100, 101], "success": [False, False], "steps": 10})
    grown = EpisodeDataset.open(dataset.root)
    table = decision_table(grown)
    _assert_same_rows(table, grown.decisions())
    assert table.shape[0] == first.shape[0] + 10
    caches = sorted(p.name for p in (dataset.root / CACHE).iterdir())
    assert len(caches) == 1 and caches[0] != folder.rsplit("/", 1)[1]


def test_a_half_written_or_foreign_table_is_never_read(dataset):
    table = decision_table(dataset)
    folder = dataset.root / CACHE / table.get(keys.EPISODE).filename.split("/")[-2]
    (dataset.root / CACHE / ".tmp-decisions-deadbeef-0000").mkdir()  # a killed build
    meta = json.loads((folder / "cache.json").read_text())
    (folder / "cache.json").write_text(json.dumps({**meta, "key": "not-this-data"}))  # a folder that lies about its key
    fresh = decision_table(EpisodeDataset.open(dataset.root))
    _assert_same_rows(fresh, dataset.decisions())
    assert json.loads((folder / "cache.json").read_text())["key"] == meta["key"]  # rebuilt in its place
    assert not list((dataset.root / CACHE).glob(".tmp-*"))


def test_a_dataset_without_shards_is_a_clear_error(tmp_path):
    (tmp_path / "empty").mkdir()
    store.write_json_atomic(tmp_path / "empty" / store.MANIFEST, {"schema_version": store.SCHEMA_VERSION, "task": "x"})
    with pytest.raises(ValueError, match="no committed shards"):
        decision_table(EpisodeDataset.open(tmp_path / "empty"))


def test_chunks_and_gathers_read_the_requested_rows(dataset):
    table = decision_table(dataset)
    ref = dataset.decisions()
    rows = torch.tensor([7, 0, 33, 5, 5])
    assert torch.equal(gather(table, rows).get(keys.CHUNK), ref.get(keys.CHUNK)[rows])
    parts = list(iter_chunks(table, torch.arange(ref.shape[0]), 16))
    assert [p.shape[0] for p in parts][:-1] == [16] * (len(parts) - 1)
    assert torch.equal(torch.cat([p.get(keys.STATE) for p in parts]), ref.get(keys.STATE))
    with pytest.raises(ValueError, match="chunk_rows"):
        next(iter_chunks(table, rows, 0))


def test_split_mask_from_the_id_columns_is_split_table(dataset):
    ref = dataset.decisions()
    table = decision_table(dataset)
    for by in ("episode", "variant"):
        split = split_table(ref, by, 0.3, 4)
        mask, val_eps, val_vars = split_mask(table.get(keys.EPISODE)[:].clone(), table.get(keys.VARIANT)[:].clone(), by, 0.3, 4)
        assert torch.equal(ref[mask].get(keys.CHUNK), split.val.get(keys.CHUNK))
        assert (val_eps, val_vars) == (split.val_episodes, split.val_variants)
    with pytest.raises(ValueError, match="'episode' or 'variant'"):
        split_mask(table.get(keys.EPISODE)[:].clone(), None, "row")


def _rss_file_kib() -> int:
    line = next(x for x in open("/proc/self/status").read().splitlines() if x.startswith("RssFile"))
    return int(line.split()[1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc and madvise")
def test_release_pages_hands_read_pages_back_and_keeps_the_data(tmp_path):
    """64 MiB read through the memory map count in the resident set until released; the data is intact after."""
    from tensordict import TensorDict

    td = TensorDict({"x": torch.arange(16 * 2**20, dtype=torch.float32)}, batch_size=[16 * 2**20]).memmap(tmp_path / "t")
    table = TensorDict.load_memmap(tmp_path / "t")
    release_pages(table)
    before = _rss_file_kib()
    total = float(table.get("x").sum())  # touches every page
    touched = _rss_file_kib()
    release_pages(table)
    after = _rss_file_kib()
    assert touched - before > 48 * 1024  # the mapped pages were resident ...
    assert touched - after > 48 * 1024  # ... and are not any more
    assert float(table.get("x").sum()) == total == float(td.get("x").sum())


def test_read_rows_reads_any_rows_of_every_dtype_in_the_order_asked(dataset):
    from rl.data.table import read_rows

    table = decision_table(dataset)
    ref = dataset.decisions()
    rows = torch.tensor([9, 3, 4, 5, 3, 0, 59, 58])  # unsorted, a run, a repeat, the last row
    for k in (keys.CHUNK, keys.SUCCESS, keys.EPISODE, keys.RETURN_TO_GO):
        got = read_rows(table.get(k), rows)
        assert got.dtype == ref.get(k).dtype and torch.equal(got, ref.get(k)[rows]), k
    assert read_rows(table.get(keys.CHUNK), torch.zeros(0, dtype=torch.int64)).shape == (0, *ref.get(keys.CHUNK).shape[1:])
    with pytest.raises(IndexError, match=r"\[0, 60\)"):
        read_rows(table.get(keys.EPISODE), torch.tensor([60]))


def test_another_process_build_is_left_alone_and_a_dead_ones_removed(dataset):
    import subprocess

    cache = dataset.root / CACHE
    cache.mkdir()
    alive = subprocess.Popen(["sleep", "30"])  # a build in progress elsewhere
    gone = subprocess.Popen(["true"])  # a build that was killed
    gone.wait()
    try:
        running = cache / f".tmp-decisions-abc-{alive.pid}-00000000"
        dead = cache / f".tmp-decisions-abc-{gone.pid}-00000000"
        running.mkdir()
        dead.mkdir()
        decision_table(dataset)
        assert running.exists() and not dead.exists()
        assert os.getpid() != alive.pid
    finally:
        alive.kill()
        alive.wait()


def test_a_training_keeps_reading_its_table_when_a_newer_build_removes_it(dataset):
    import shutil

    from rl.data.table import read_rows

    table = decision_table(dataset)
    rows = torch.tensor([3, 1])
    before = read_rows(table.get(keys.CHUNK), rows)
    shutil.rmtree(dataset.root / CACHE)  # what remove_stale does to an older version's table
    assert torch.equal(read_rows(table.get(keys.CHUNK), rows), before)
