"""An imported dataset trains the same critic as the original (same seed, same split: same
metrics and weights), and the import never writes over a folder that is not a dataset."""

import pytest
import torch

from rl.critics import load as load_critic
from rl.critics.fit import train_critic_from_config
from rl.data.formats import export_dataset, import_dataset
from rl.data.formats.importing import write_dataset

TIMING = ("train_time_s", "train_samples_per_s", "wall_time_s")


def _train(dataset, out):
    path, metrics = train_critic_from_config(
        {
            "within_state": {"states": 0},
            "critic": {"name": "mc", "hidden_sizes": [16], "ensemble_size": 2, "epochs": 2},
            "dataset": str(dataset),
            "seed": 0,
            "split_by": "episode",
            "val_fraction": 0.4,
            "split_seed": 0,
            "logger": "none",
            "progress": False,
            "torch_threads": 1,
            "out": str(out),
        }
    )
    return load_critic(path), {k: v for k, v in metrics.items() if k not in (*TIMING, "dataset", "dataset_hash", "config")}


def test_a_critic_trained_on_an_imported_dataset_equals_one_trained_on_the_original(lift, tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    export_dataset({"dataset": str(lift.root), "format": "lerobot", "out": str(tmp_path / "lerobot")})
    summary = export_dataset({"dataset": str(lift.root), "format": "minari", "out": None})
    via_lerobot = import_dataset({"format": "lerobot", "path": str(tmp_path / "lerobot"), "out": str(tmp_path / "a")})
    via_minari = import_dataset({"format": "minari", "path": summary["dataset_id"], "out": str(tmp_path / "b")})
    critic, metrics = _train(lift.root, tmp_path / "c0")
    assert metrics["epochs"] == 2 and metrics["val_rows"] > 0
    for i, imported in enumerate((via_lerobot, via_minari)):
        other, other_metrics = _train(imported, tmp_path / f"c{i + 1}")
        assert other_metrics == metrics
        theirs = other.state_dict()
        assert all(torch.equal(v, theirs[k]) for k, v in critic.state_dict().items())


def test_the_import_replaces_only_a_dataset(lift, tmp_path):
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "todo.txt").write_text("mine")
    with pytest.raises(ValueError, match="overwrite=true"):
        write_dataset(tmp_path / "notes", lift.steps(), lift.decisions(), lift.manifest)
    with pytest.raises(ValueError, match="not a chunk-rerank dataset"):
        write_dataset(tmp_path / "notes", lift.steps(), lift.decisions(), lift.manifest, overwrite=True)
    assert (tmp_path / "notes" / "todo.txt").read_text() == "mine"
