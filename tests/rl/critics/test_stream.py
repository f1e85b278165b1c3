"""Streaming critic training (``train_critic_stream``, what ``train_critic_from_config`` runs)
against the in-memory path, on datasets written to disk: the same split, batches, metrics and
weights, read from a memmap table in batches, never the whole table."""

from __future__ import annotations

import math

import pytest
import torch

from rl import keys
from rl.critics import train_mc
from rl.critics.fit import choose_split, choose_split_rows, train_critic_from_config
from rl.critics.train import train_critic, train_critic_stream
from rl.data.dataset import EpisodeDataset, open_datasets
from rl.data.table import decision_table, is_file_backed
from tests.rl.synthetic_decisions import make_decisions, write_dataset

CRITIC = dict(
    name="mc",
    hidden_sizes=[32, 32],
    ensemble_size=3,
    batch_size=64,
    epochs=4,
    lr=3e-3,
    device="cpu",
    stop_fraction=0.2,
    patience=2,
    eval_batch_size=100,
)


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    root = tmp_path_factory.mktemp("stream")
    a = write_dataset(root / "a", make_decisions(60, seed=3), shards=3)
    b = write_dataset(root / "b", make_decisions(30, seed=4), shards=2)
    return a, b


def _config(dataset, out, **critic) -> dict:
    return {
        "dataset": dataset,
        "critic": {**CRITIC, **critic},
        "seed": 5,
        "split_by": "episode",
        "val_fraction": 0.25,
        "split_seed": 2,
        "logger": "none",
        "progress": False,
        "torch_threads": 1,
        "out": str(out),
        "within_state": {"states": 0},
    }


def _in_memory(cfg: dict):
    """What ``train_critic_from_config`` did before streaming: ``ds.split`` of ``ds.decisions()``, then ``train_critic``."""
    ds = open_datasets(cfg["dataset"])
    _, split = choose_split(ds, cfg["split_by"], cfg["val_fraction"], cfg["split_seed"])
    critic_cfg = {**cfg["critic"], "seed": cfg["seed"], "gamma": float(ds.manifest["gamma"])}
    state_names = [f"{n}[{i}]" for n, size in ds.manifest["state_layout"] for i in range(size)]
    return split, train_critic(
        critic_cfg, split.train, split.val, progress=False, task=ds.task, state_names=state_names, dataset_hash=ds.hash
    )


def _same_history(a: list[dict], b: list[dict]) -> None:
    assert len(a) == len(b) and len(a) > 0
    for ra, rb in zip(a, b):
        assert ra.keys() == rb.keys()
        for k in ra:
            assert (
                (math.isnan(ra[k]) and math.isnan(rb[k])) if isinstance(ra[k], float) and math.isnan(ra[k]) else ra[k] == rb[k]
            ), k


def _same_weights(a: torch.nn.Module, b: torch.nn.Module) -> None:
    sa, sb = a.state_dict(), b.state_dict()
    assert sa.keys() == sb.keys()
    for k in sa:
        assert torch.equal(sa[k], sb[k]), k


@pytest.mark.parametrize("loss, split_by", [("hl_gauss", "episode"), ("mse", "variant")])
def test_streamed_training_equals_in_memory_training(datasets, tmp_path, loss, split_by):
    cfg = _config(str(datasets[0]), tmp_path / "run", loss=loss)
    cfg["split_by"] = split_by
    split, (mem_critic, mem_metrics) = _in_memory(cfg)
    path, metrics = train_critic_from_config(cfg)
    streamed = torch.load(path, weights_only=False)
    mem_path = mem_critic.save(tmp_path / "mem.pt")
    in_memory = torch.load(mem_path, weights_only=False)
    for part in ("weights", "normalization"):
        for name in in_memory[part]:
            a, b = in_memory[part][name], streamed[part][name]
            assert (
                torch.equal(a, b)
                if isinstance(a, torch.Tensor)
                else a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
            ), name
    assert in_memory["value_range"] == streamed["value_range"]
    _same_history(mem_metrics["history"], metrics["history"])
    assert metrics["best_epoch"] == mem_metrics["best_epoch"] and metrics["train_rows"] == mem_metrics["train_rows"]
    assert metrics["val_episodes"] == split.val_episodes and metrics["val_variants"] == split.val_variants
    assert metrics["val_rows"] == split.val.shape[0] > 0


def test_union_streams_like_the_union_in_memory(datasets, tmp_path):
    cfg = _config([str(d) for d in datasets], tmp_path / "run")
    _, (mem_critic, mem_metrics) = _in_memory(cfg)
    path, metrics = train_critic_from_config(cfg)
    _same_weights(mem_critic, __import__("rl.critics", fromlist=["load"]).load(path))
    _same_history(mem_metrics["history"], metrics["history"])


def test_statistics_in_many_chunks_give_the_same_weights(datasets):
    """``stats_rows`` 25 folds the normaliser statistics over ten chunks and more (Chan's merge in float64)."""
    ds = EpisodeDataset.open(datasets[0])
    table = decision_table(ds)
    train_rows, val_rows, _, _ = choose_split_rows(table, "episode", 0.25, 2)
    one, m_one = train_critic_stream({**CRITIC, "seed": 1}, table, train_rows, val_rows, progress=False, task="synthetic_reach")
    many, m_many = train_critic_stream(
        {**CRITIC, "seed": 1}, table, train_rows, val_rows, progress=False, task="synthetic_reach", stats_rows=25
    )
    assert train_rows.numel() > 10 * 25
    _same_weights(one, many)
    _same_history(m_one["history"], m_many["history"])
    assert not one.training and not many.training  # handed back in eval mode, as train_critic does


def test_streaming_reads_batches_of_a_file_backed_table(datasets, monkeypatch):
    """The training never holds the table: each read is a gather of at most a batch (or a
    statistics chunk) of rows from memory-mapped files."""
    ds = EpisodeDataset.open(datasets[0])
    table = decision_table(ds)
    assert is_file_backed(table)
    reads: list[tuple[bool, int]] = []
    real_gather = train_mc.gather

    def spy(t, rows):
        reads.append((is_file_backed(t), int(rows.numel())))
        return real_gather(t, rows)

    monkeypatch.setattr(train_mc, "gather", spy)
    train_rows, val_rows, _, _ = choose_split_rows(table, "episode", 0.25, 2)
    train_critic_stream(CRITIC, table, train_rows, val_rows, progress=False, task="synthetic_reach", stats_rows=80)
    assert len(reads) > 10 and all(backed for backed, _ in reads)
    assert max(n for _, n in reads) <= max(CRITIC["batch_size"], CRITIC["eval_batch_size"], 80) < train_rows.numel()


def test_latent_critic_streams_like_in_memory(datasets, tmp_path):
    """``cql_latent``: VAE warm start, plan encoding and CQL batches read from the table; statistics in many chunks."""
    latent = dict(
        name="cql_latent",
        hidden_sizes=[32, 32],
        vae_hidden_sizes=[32, 32],
        batch_size=64,
        vae_epochs=2,
        epochs=2,
        chunk_frame="relative",
        device="cpu",
        eval_batch_size=100,
        seed=5,
    )
    cfg = _config(str(datasets[0]), tmp_path / "run")
    cfg["critic"] = latent
    _, (mem_critic, mem_metrics) = _in_memory(cfg)
    ds = EpisodeDataset.open(datasets[0])
    table = decision_table(ds)
    train_rows, val_rows, _, _ = choose_split_rows(table, "episode", 0.25, 2)
    state_names = [f"{n}[{i}]" for n, size in ds.manifest["state_layout"] for i in range(size)]
    critic, metrics = train_critic_stream(
        {**latent, "gamma": float(ds.manifest["gamma"])},
        table,
        train_rows,
        val_rows,
        progress=False,
        task=ds.task,
        state_names=state_names,
        stats_rows=40,
    )
    _same_weights(mem_critic, critic)
    _same_history(mem_metrics["history"], metrics["history"])
    assert [h["phase"] for h in metrics["history"]] == ["vae", "vae", "cql", "cql"]


def test_bad_rows_are_clear_errors(datasets):
    table = decision_table(EpisodeDataset.open(datasets[0]))
    n = table.shape[0]
    with pytest.raises(ValueError, match=r"outside \[0, "):
        train_critic_stream(CRITIC, table, torch.tensor([0, n]), None, progress=False)
    with pytest.raises(ValueError, match="integer tensor"):
        train_critic_stream(CRITIC, table, torch.tensor([0.0, 1.0]), None, progress=False)
    with pytest.raises(ValueError, match="empty"):
        train_critic_stream(CRITIC, table, torch.zeros(0, dtype=torch.int64), None, progress=False)
    with pytest.raises(ValueError, match="lacks key"):
        train_critic_stream(CRITIC, table.exclude(keys.RETURN_TO_GO), torch.arange(n), None, progress=False)
