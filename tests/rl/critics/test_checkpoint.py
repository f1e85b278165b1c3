"""Checkpoints: round trip, layout checks at load time and at score time."""

from __future__ import annotations

import pytest
import torch

import rl.critics
from rl import keys
from rl.critics import LatentPlanCritic, MCCritic

from tests.rl.synthetic_decisions import make_decisions


@pytest.mark.parametrize("run", ["mc_mse_run", "mc_hl_run", "latent_run"])
def test_save_load_round_trip_gives_identical_scores(run, request, tmp_path) -> None:
    critic, _ = request.getfixturevalue(run)
    path = critic.save(tmp_path / "critic.pt", dataset_hash="sha256:abc123")
    loaded = rl.critics.load(path)
    assert type(loaded) is type(critic) and not loaded.training
    assert loaded.dataset_hash == "sha256:abc123"
    td = make_decisions(5, seed=11)[:5]
    chunks = make_decisions(5, seed=12)[:15].get(keys.CHUNK).view(5, 3, 4, 16)
    for a, b in zip(critic.score(td, chunks), loaded.score(td, chunks)):
        assert torch.equal(a, b)
    if isinstance(critic, LatentPlanCritic):
        g1, g2 = torch.Generator().manual_seed(0), torch.Generator().manual_seed(0)
        assert torch.equal(critic.propose(td, 4, g1), loaded.propose(td, 4, g2))


def test_checkpoint_contents(mc_hl_run, tmp_path) -> None:
    critic, _ = mc_hl_run
    path = critic.save(tmp_path / "c.pt", dataset_hash="h")
    ckpt = torch.load(path, weights_only=True)
    assert ckpt["critic"] == "mc" and ckpt["format_version"] == 1
    assert ckpt["config"]["loss"] == "hl_gauss" and ckpt["config"]["ensemble_size"] == 5
    assert ckpt["obs_layout"] == {
        "task": "synthetic_reach",
        "state_dim": 9,
        "chunk_len": 4,
        "action_dim": 16,
        "has_pose": True,
        "has_joints": True,
        "state_names": None,
    }
    assert set(ckpt["normalization"]) == {"features.obs_norm", "features.chunk_norm", "return_norm"}
    assert set(ckpt["normalization"]["features.obs_norm"]) == {"count", "mean", "var", "std"}
    assert ckpt["value_range"] == pytest.approx(critic.value_range())
    assert not any("norm." in k for k in ckpt["weights"])


def test_layout_mismatch_names_every_differing_field(mc_mse_run, tmp_path) -> None:
    critic, _ = mc_mse_run
    path = critic.save(tmp_path / "c.pt")
    expected_ok = {"task": "synthetic_reach", "state_dim": 9, "chunk_len": 4}
    assert isinstance(rl.critics.load(path, expect_layout=expected_ok), MCCritic)
    with pytest.raises(ValueError) as err:
        rl.critics.load(path, expect_layout={"task": "lift_cube", "state_dim": 30, "chunk_len": 16, "action_dim": 16})
    msg = str(err.value)
    assert "task: saved 'synthetic_reach', expected 'lift_cube'" in msg
    assert "state_dim: saved 9, expected 30" in msg
    assert "chunk_len: saved 4, expected 16" in msg
    assert "action_dim" not in msg
    with pytest.raises(ValueError, match="unknown field"):
        rl.critics.load(path, expect_layout={"statedim": 9})


def test_load_rejects_foreign_files(tmp_path) -> None:
    bad = tmp_path / "bad.pt"
    torch.save({"weights": {}}, bad)
    with pytest.raises(ValueError, match="not a critic checkpoint.*chunk-rerank/critic"):
        rl.critics.load(bad)


def test_score_rejects_wrong_state_dim_and_chunk_shape(mc_mse_run) -> None:
    critic, _ = mc_mse_run
    td = make_decisions(3)[:3]
    good = td.get(keys.CHUNK).unsqueeze(1)
    wrong_state = td.clone()
    wrong_state.set(keys.STATE, torch.zeros(3, 7))
    with pytest.raises(ValueError, match=r"state_dim=9.*expected \[B, 9\]"):
        critic.score(wrong_state, good)
    with pytest.raises(ValueError, match=r"expected \[3, n, 4, 16\]"):
        critic.score(td, torch.zeros(3, 2, 5, 16))
    with pytest.raises(ValueError, match=r"expected \[3, n, 4, 16\]"):
        critic.score(td, torch.zeros(2, 2, 4, 16))
    with pytest.raises(ValueError, match=r"\[B, n, T, D\]"):
        critic.score(td, torch.zeros(3, 4, 16))
    with pytest.raises(ValueError, match="lacks"):
        critic.score(td.exclude(keys.POSE), good)
