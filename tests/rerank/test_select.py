"""Selectors, the safe one above all: it executes the base's own choice unless the critic is sure."""

import pytest
import torch

from rerank.parts import SELECTORS
from rerank.select import ArgmaxSelector, SafeSelector, make_selector


def test_safe_takes_a_clear_advantage_and_keeps_the_base_on_a_doubtful_one():
    mean = torch.tensor([[0.0, 1.0, 0.5], [0.0, 0.1, 0.05]])
    std = torch.tensor([[0.1, 0.1, 0.1], [0.2, 0.2, 0.2]])
    idx, kept = SafeSelector().decide(mean, std)
    # row 0: advantage 1.0 > sqrt(0.01 + 0.01) = 0.14 -> the critic's pick; row 1: 0.1 < 0.28 -> candidate 0
    assert idx.tolist() == [1, 0]
    assert kept.tolist() == [False, True]


def test_safe_reads_the_members_disagreement_about_the_difference():
    # the members disagree about the level of the state (+-1) but agree that candidate 1 is better by 0.3
    level = torch.tensor([-1.0, 0.0, 1.0])[:, None, None]
    members = level + torch.tensor([[[0.0, 0.3, 0.1]]])  # [K=3, B=1, n=3]
    std, mean = torch.std_mean(members, 0, correction=0)
    idx, kept = SafeSelector().decide(mean, std, members=members)
    assert idx.tolist() == [1] and kept.tolist() == [False]
    # without the members the bound sqrt(std_1^2 + std_0^2) = 1.15 > 0.3 keeps the base
    idx, kept = SafeSelector().decide(mean, std)
    assert idx.tolist() == [0] and kept.tolist() == [True]
    # members that disagree about the difference itself keep the base
    members = torch.tensor([[[0.0, 0.9]], [[0.0, -0.5]], [[0.0, 0.2]]])
    std, mean = torch.std_mean(members, 0, correction=0)
    assert SafeSelector().decide(mean, std, members=members)[0].tolist() == [0]


def test_safe_margin_and_kappa_zero_is_argmax_when_better():
    mean = torch.tensor([[0.0, 0.2, 0.1]])
    std = torch.full_like(mean, 0.5)
    assert SafeSelector(kappa=0.0).decide(mean, std)[0].tolist() == [1]
    assert SafeSelector(kappa=0.0, margin=0.25).decide(mean, std)[0].tolist() == [0]
    # the base's own choice as the critic's favourite is never "kept against the critic"
    idx, kept = SafeSelector().decide(torch.tensor([[1.0, 0.0]]), torch.zeros(1, 2))
    assert idx.tolist() == [0] and kept.tolist() == [False]


def test_overruling_the_bases_mode_takes_mode_kappa_disagreements():
    # the pick beats candidate 0 by 2 of the members' disagreements about the difference
    members = torch.tensor([[[0.0, 1.0]], [[0.0, 3.0]]])  # [K=2, B=1, n=2]: difference 2 +- 1
    std, mean = torch.std_mean(members, 0, correction=0)
    sel = SafeSelector()
    assert sel.decide(mean, std, members=members)[0].tolist() == [1]  # a draw: kappa 1
    idx, kept = sel.decide(mean, std, members=members, base_is_mode=True)  # the mode: mode_kappa 4
    assert idx.tolist() == [0] and kept.tolist() == [True]
    assert SafeSelector(mode_kappa=1.5).decide(mean, std, members=members, base_is_mode=True)[0].tolist() == [1]


def test_safe_equals_argmax_with_a_certain_critic():
    g = torch.Generator().manual_seed(0)
    mean = torch.randn(64, 16, generator=g)
    std = torch.zeros_like(mean)
    expect = ArgmaxSelector()(mean, std)
    # zero disagreement: the argmax wherever it beats candidate 0 at all (ties keep candidate 0)
    assert torch.equal(SafeSelector()(mean, std), expect)


def test_bad_settings_and_names_are_refused():
    with pytest.raises(ValueError, match="kappa, mode_kappa and margin >= 0"):
        SafeSelector(kappa=-1.0)
    with pytest.raises(ValueError, match="mode_kappa=-2.0"):
        SafeSelector(mode_kappa=-2.0)
    with pytest.raises(ValueError, match="unknown selector 'best'"):
        make_selector("best")
    with pytest.raises(ValueError, match=r"members must be \[K, B, n\]"):
        SafeSelector().decide(torch.zeros(2, 3), torch.zeros(2, 3), members=torch.zeros(4, 2, 2))
    assert "safe" in SELECTORS and make_selector("safe", kappa=2.0).kappa == 2.0
