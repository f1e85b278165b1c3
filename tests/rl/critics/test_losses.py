"""HL-Gauss / two-hot histogram loss against hand-computed values, and the squared error."""

from __future__ import annotations

import pytest
import torch

from rl.critics.losses import HLGauss, squared_error, value_range


def test_hl_gauss_matches_hand_computed_case() -> None:
    # 3 bins on [0, 3]: edges 0, 1, 2, 3, centres 0.5, 1.5, 2.5, width 1, sigma = 0.75.
    # Target y = 1: Phi((e - 1) / 0.75) at the edges = 0.091211, 0.5, 0.908789, 0.996170.
    # Masses 0.408789, 0.408789, 0.087381 over Z = 0.996170 - 0.091211 = 0.904958
    #   -> p = 0.451721, 0.451721, 0.096558.
    # Logits 0, 1, 2: log-softmax = l - log(1 + e + e^2) = -2.407606, -1.407606, -0.407606
    #   -> CE = 0.451721 * 2.407606 + 0.451721 * 1.407606 + 0.096558 * 0.407606 = 1.762769.
    # Softmax 0.090031, 0.244728, 0.665241 -> value = 0.5 p0 + 1.5 p1 + 2.5 p2 = 2.075210.
    hl = HLGauss(num_bins=3, v_min=0.0, v_max=3.0, sigma_ratio=0.75)
    assert hl.centers.tolist() == pytest.approx([0.5, 1.5, 2.5])
    probs = hl.target_probs(torch.tensor([1.0]))
    assert probs[0].tolist() == pytest.approx([0.451721, 0.451721, 0.096558], abs=1e-6)
    logits = torch.tensor([[0.0, 1.0, 2.0]])
    assert float(hl.loss(logits, torch.tensor([1.0]))) == pytest.approx(1.762769, abs=1e-5)
    assert float(hl.value(logits)) == pytest.approx(2.075210, abs=1e-5)


def test_two_hot_splits_mass_between_neighbouring_centres() -> None:
    hl = HLGauss(num_bins=3, v_min=0.0, v_max=3.0, sigma_ratio=0.0)
    probs = hl.target_probs(torch.tensor([1.25, 0.0, 3.0]))
    assert probs[0].tolist() == pytest.approx([0.25, 0.75, 0.0])  # 1.25 = 0.25 * 0.5 + 0.75 * 1.5
    assert probs[1].tolist() == pytest.approx([1.0, 0.0, 0.0])  # below the first centre: clipped
    assert probs[2].tolist() == pytest.approx([0.0, 0.0, 1.0])


def test_hl_gauss_targets_are_distributions_and_broadcast_over_members() -> None:
    hl = HLGauss(num_bins=11, v_min=-2.0, v_max=2.0)
    y = torch.tensor([-5.0, -1.3, 0.0, 0.7, 9.0])  # out of range values are clipped
    probs = hl.target_probs(y)
    assert torch.allclose(probs.sum(-1), torch.ones(5))
    assert (probs >= 0).all()
    logits = torch.randn(4, 5, 11)  # 4 members, 5 rows
    per_row = hl.loss(logits, y)
    assert per_row.shape == (4, 5)
    assert torch.allclose(per_row[2], hl.loss(logits[2], y))
    # a near-delta softmax on the bin of y reads back close to its centre
    sharp = torch.full((11,), -50.0)
    sharp[5] = 50.0
    assert float(hl.value(sharp)) == pytest.approx(float(hl.centers[5]), abs=1e-6)


def test_value_range_adds_margin_and_handles_constant_returns() -> None:
    assert value_range(torch.tensor([0.0, 1.0, 2.0]), margin=0.1) == pytest.approx((-0.2, 2.2))
    assert value_range(torch.tensor([3.0, 3.0])) == pytest.approx((2.0, 4.0))
    with pytest.raises(ValueError, match="NaN"):
        value_range(torch.tensor([0.0, float("nan")]))
    with pytest.raises(ValueError, match="v_max > v_min"):
        HLGauss(5, 1.0, 1.0)


def test_squared_error_is_elementwise() -> None:
    assert squared_error(torch.tensor([1.0, 3.0]), torch.tensor([0.0, 1.0])).tolist() == [1.0, 4.0]
