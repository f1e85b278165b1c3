"""rl/robot/roundtrip.py: the round-trip statistics, the random joint pairs and the table."""

import math

import pytest
import torch

from rl.robot.roundtrip import QUANTILES, format_table, random_joint_pairs, roundtrip, summarise


def test_summarise_known_quantiles_ignoring_nonfinite():
    x = torch.cat([torch.arange(1001, dtype=torch.float64) / 1000, torch.tensor([float("nan"), float("inf")])])
    stats = summarise(x)
    assert set(stats) == {*QUANTILES, "max"}
    assert stats == pytest.approx({"median": 0.5, "p95": 0.95, "p99": 0.99, "p999": 0.999, "max": 1.0}, abs=1e-12)
    assert all(math.isnan(v) for v in summarise(torch.tensor([float("nan")])).values())


def test_random_joint_pairs_stay_within_limits_and_delta(kin):
    q, a = random_joint_pairs(kin, 500, seed=3, max_delta=0.1)
    for j in (q, a):
        assert (j >= kin.lower).all() and (j <= kin.upper).all()
    assert (a - q).abs().max() <= 0.1 + 1e-12 and (a - q).abs().max() > 0.09
    torch.testing.assert_close(a[:, [5, 11]], q[:, [5, 11]], rtol=0, atol=0)
    torch.testing.assert_close(random_joint_pairs(kin, 500, seed=3)[1], a, rtol=0, atol=0)  # seeded
    assert not torch.equal(random_joint_pairs(kin, 500, seed=4)[1], a)


def test_roundtrip_report_and_batching(kin, ik):
    q, a = random_joint_pairs(kin, 60, seed=5)
    whole = roundtrip(kin, ik, q, a)
    split = roundtrip(kin, ik, q, a, batch_size=7)
    # same errors (the flat arrays are laid out batch by batch, so compare them sorted)
    torch.testing.assert_close(split.position_m.sort().values, whole.position_m.sort().values, rtol=0, atol=1e-12)
    torch.testing.assert_close(split.orientation_deg.sort().values, whole.orientation_deg.sort().values, rtol=0, atol=1e-9)
    report = whole.report()
    assert report["samples"] == 60 and report["arm_samples"] == 120 and report["nan_count"] == 0
    assert report["targets_per_s"] > 0
    assert report["position_m"]["median"] < 1e-6 and report["orientation_deg"]["median"] < 1e-4
    assert report["position_m"]["max"] >= report["position_m"]["p99"] >= report["position_m"]["median"]
    table = format_table(report)
    assert "60 samples" in table and "nan count" in table and table.count("\n") == 2 + 10 + 2 - 1


def test_roundtrip_rejects_mismatched_joints(kin, ik):
    with pytest.raises(ValueError, match=r"\[N, 12\]"):
        roundtrip(kin, ik, torch.zeros(3, 12), torch.zeros(4, 12))
