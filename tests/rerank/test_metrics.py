"""rerank.metrics (success rates, paired tests, branched ranking) against hand-computed values, plus properties.

The arithmetic behind each expected value is written next to it, so a failure can be checked by
hand rather than against another implementation.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rerank import metrics as M

FAST = settings(max_examples=60, deadline=None)


def _no_warnings(fn, *args, **kwargs):
    """Call fn and fail on any warning it emits."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return fn(*args, **kwargs)


# ---------------------------------------------------------------------------------------------
# success rates: Wilson intervals
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "k, n, low, high",
    [
        # tabulated Wilson 95% intervals (z = 1.96)
        (8, 10, 0.4902, 0.9433),  # centre .99208/1.38416 = .71674, half .31362/1.38416 = .22658
        (0, 10, 0.0, 0.2775),  # high = 2 * (.19208 / 1.38416)
        (10, 10, 0.7225, 1.0),  # mirror of 0/10
        (50, 100, 0.4038, 0.5962),  # half = 1.96 * sqrt(.0025 + .000096) / 1.038416
        (1, 1, 0.2065, 1.0),  # centre (1 + 1.9208)/4.8416 = .60327, half 1.96*.98/4.8416 = .39673
    ],
)
def test_wilson_tabulated(k, n, low, high):
    lo, hi = M.wilson_interval(k, n)
    assert lo == pytest.approx(low, abs=1e-4)
    assert hi == pytest.approx(high, abs=1e-4)


def test_wilson_edges_exact_and_n0():
    assert M.wilson_interval(0, 10)[0] == 0.0
    assert M.wilson_interval(10, 10)[1] == 1.0
    assert M.wilson_interval(0, 0) == (0.0, 1.0)


def test_wilson_confidence_widens():
    lo95, hi95 = M.wilson_interval(8, 10, 0.95)
    lo99, hi99 = M.wilson_interval(8, 10, 0.99)
    assert lo99 < lo95 and hi99 > hi95


def test_wilson_rejects_bad_input():
    for args in [(11, 10), (-1, 10), (2.5, 10), (1, 10, 1.0), (1, 10, 0.0), ("3", 10)]:
        with pytest.raises(ValueError):
            M.wilson_interval(*args)


@FAST
@given(st.integers(0, 500), st.data())
def test_wilson_contains_estimate(n, data):
    k = data.draw(st.integers(0, n))
    lo, hi = M.wilson_interval(k, n)
    assert 0.0 <= lo <= hi <= 1.0
    if n:
        assert lo <= k / n <= hi


# ---------------------------------------------------------------------------------------------
# mcnemar
# ---------------------------------------------------------------------------------------------


def _paired(n11: int, n10: int, n01: int, n00: int) -> tuple[np.ndarray, np.ndarray]:
    """Paired outcomes with the given 2x2 table (first digit: a succeeded, second: b)."""
    a = np.array([1] * n11 + [1] * n10 + [0] * n01 + [0] * n00, dtype=bool)
    b = np.array([1] * n11 + [0] * n10 + [1] * n01 + [0] * n00, dtype=bool)
    return a, b


def test_mcnemar_exact_hand():
    # b01 = 1 (a fail, b ok), b10 = 6; d = 7, under H0 b01 ~ Bin(7, 1/2)
    # p = 2 * P(X <= 1) = 2 * (C(7,0) + C(7,1)) / 2^7 = 2 * 8 / 128 = 0.125
    a, b = _paired(n11=5, n10=6, n01=1, n00=3)
    r = M.mcnemar(a, b)
    assert (r["b01"], r["b10"]) == (1, 6)
    assert r["method"] == "exact"
    assert r["statistic"] == 1.0
    assert r["p_value"] == pytest.approx(0.125)
    # b01 = 0, b10 = 5: p = 2 * 1/32
    assert M.mcnemar(*_paired(2, 5, 0, 2))["p_value"] == pytest.approx(0.0625)
    # balanced discordance: p = 1
    assert M.mcnemar(*_paired(1, 3, 3, 1))["p_value"] == pytest.approx(1.0)


def test_mcnemar_chi2_hand():
    # b01 = 10, b10 = 20, d = 30 >= 25: chi2 = (|10 - 20| - 1)^2 / 30 = 81/30 = 2.7
    # p = P(chi2_1 > 2.7) = P(|Z| > sqrt 2.7 = 1.6432) = erfc(sqrt(2.7 / 2)) = 0.100348
    r = M.mcnemar(*_paired(n11=40, n10=20, n01=10, n00=30))
    assert (r["b01"], r["b10"]) == (10, 20)
    assert r["method"] == "chi2_cc"
    assert r["statistic"] == pytest.approx(2.7)
    assert r["p_value"] == pytest.approx(0.100348, abs=1e-6)
    assert r["p_value"] == pytest.approx(math.erfc(math.sqrt(2.7 / 2)))
    # |b01 - b10| = 1: correction floors the statistic at 0 -> p = 1
    r = M.mcnemar(*_paired(0, 13, 12, 0))
    assert r["method"] == "chi2_cc" and r["statistic"] == 0.0 and r["p_value"] == pytest.approx(1.0)


def test_mcnemar_exact_known_values():
    # b01 = 1, b10 = 9, d = 10: p = 2 * (C(10,0) + C(10,1)) / 2^10 = 22 / 1024 = 0.021484375 exactly
    r = M.mcnemar(*_paired(n11=4, n10=9, n01=1, n00=6))
    assert (r["b01"], r["b10"], r["method"]) == (1, 9, "exact") and r["p_value"] == 0.021484375
    # the chi-square would say otherwise on the same table: (|1 - 9| - 1)^2 / 10 = 4.9, p = 0.0269
    assert math.erfc(math.sqrt(4.9 / 2)) == pytest.approx(0.026857, abs=1e-6) != r["p_value"]
    # symmetric in the direction of the discordance; 24 pairs, 12 vs 12 -> p = 1 exactly
    assert M.mcnemar(*_paired(0, 1, 9, 0))["p_value"] == 0.021484375
    assert M.mcnemar(*_paired(0, 12, 12, 0))["p_value"] == 1.0
    # b01 = 0, b10 = 24: p = 2 / 2^24
    assert M.mcnemar(*_paired(0, 24, 0, 0))["p_value"] == 2.0 / 2**24


def test_mcnemar_branch_boundary():
    # 24 discordant pairs -> exact, 25 -> chi-square
    assert M.mcnemar(*_paired(0, 12, 12, 0))["method"] == "exact"
    assert M.mcnemar(*_paired(0, 13, 12, 0))["method"] == "chi2_cc"


def test_mcnemar_no_discordant():
    r = M.mcnemar([1, 0, 1], [1, 0, 1])
    assert r["b01"] == r["b10"] == 0
    assert r["p_value"] == 1.0


def test_mcnemar_rejects_bad_input():
    with pytest.raises(ValueError, match="same shape"):
        M.mcnemar([1, 0, 1], [1, 0])
    with pytest.raises(ValueError, match="boolean"):
        M.mcnemar([1, 0, 0.5], [1, 0, 1])


@FAST
@given(st.lists(st.tuples(st.booleans(), st.booleans()), min_size=1, max_size=80))
def test_mcnemar_symmetric(pairs):
    a = np.array([p[0] for p in pairs])
    b = np.array([p[1] for p in pairs])
    ab, ba = M.mcnemar(a, b), M.mcnemar(b, a)
    assert (ab["b01"], ab["b10"]) == (ba["b10"], ba["b01"])
    assert ab["p_value"] == pytest.approx(ba["p_value"])
    assert 0.0 <= ab["p_value"] <= 1.0


# ---------------------------------------------------------------------------------------------
# headroom
# ---------------------------------------------------------------------------------------------


def test_headroom_hand():
    # (.6 - .4) / (.8 - .4) = .5
    assert M.headroom_captured(0.6, 0.4, 0.8) == pytest.approx(0.5)
    assert M.headroom_captured(0.8, 0.4, 0.8) == pytest.approx(1.0)
    # worse than base: (.3 - .4) / .4 = -.25 (not clipped)
    assert M.headroom_captured(0.3, 0.4, 0.8) == pytest.approx(-0.25)
    assert math.isnan(M.headroom_captured(0.5, 0.4, 0.4))
    with pytest.raises(ValueError):
        M.headroom_captured(float("nan"), 0.4, 0.8)


# ---------------------------------------------------------------------------------------------
# branched: within-state spearman, top-1, regret ratio
# ---------------------------------------------------------------------------------------------


def test_within_state_spearman_hand():
    pred = [[1, 2, 3], [1, 3, 2], [1, 1, 1], [5, 6, 7]]
    truth = [[1, 2, 3], [1, 2, 3], [1, 2, 3], [4, 4, 4]]
    # row 0: rho = 1; row 1: d = (0, 1, -1), rho = 1 - 6*2/(3*8) = .5
    # row 2: constant pred, varying truth -> 0; row 3: constant truth -> skipped
    # mean(1, .5, 0) = .5
    assert _no_warnings(M.within_state_spearman, pred, truth) == pytest.approx(0.5)
    assert math.isnan(_no_warnings(M.within_state_spearman, [[1, 2]], [[3, 3]]))


def test_top1_agreement_hand():
    pred = [[0.1, 0.9, 0.5], [0.8, 0.1, 0.2], [0.3, 0.3, 0.1]]
    truth = [[1, 5, 2], [1, 3, 3], [2, 2, 0]]
    # row 0: pick 1 -> 5 = max, ok; row 1: pick 0 -> 1 < 3, miss
    # row 2: pred tie -> lowest index 0 -> 2 = max (tied with index 1), ok  => 2/3
    assert M.top1_agreement(pred, truth) == pytest.approx(2 / 3)
    # tie in truth: picking either tied best counts
    assert M.top1_agreement([[0, 1, 0]], [[3, 3, 1]]) == 1.0
    assert M.top1_agreement([[1, 0, 0]], [[3, 3, 1]]) == 1.0
    assert M.top1_agreement([[0, 0, 1]], [[3, 3, 1]]) == 0.0


def test_regret_ratio_hand():
    truth = np.array([[0.0, 1.0, 2.0], [0.0, 0.0, 3.0]])
    pred = np.array([[0.0, 9.0, 1.0], [5.0, 1.0, 2.0]])
    # picks: row 0 -> idx 1 (truth 1), row 1 -> idx 0 (truth 0)
    # critic regret: (2-1 + 3-0)/2 = 2; random regret: (2-1 + 3-1)/2 = 1.5 -> 4/3
    assert M.regret_ratio(pred, truth) == pytest.approx(4 / 3)
    # worst pick in both: (2 + 3)/2 / 1.5 = 5/3
    assert M.regret_ratio(-truth, truth) == pytest.approx(5 / 3)
    assert M.regret_ratio(truth, truth) == 0.0
    # all truths constant -> every pick is equally good, ratio undefined
    assert math.isnan(M.regret_ratio([[1, 2, 3]], [[0.1, 0.1, 0.1]]))


@FAST
@given(st.integers(1, 6), st.integers(1, 6), st.data())
def test_branched_properties(m, n, data):
    ints = st.lists(st.integers(-3, 3), min_size=m * n, max_size=m * n)
    truth = np.array(data.draw(ints), dtype=float).reshape(m, n) / 3.0  # /3: non-exact floats
    pred = np.array(data.draw(ints), dtype=float).reshape(m, n)
    assert M.top1_agreement(truth, truth) == 1.0
    rr_self = M.regret_ratio(truth, truth)
    rr = M.regret_ratio(pred, truth)
    constant = np.all(truth == truth[:, :1], axis=1).all()
    if constant:
        assert math.isnan(rr_self) and math.isnan(rr)
    else:
        assert rr_self == 0.0
        assert rr >= 0.0
    rho = M.within_state_spearman(pred, truth)
    assert math.isnan(rho) or -1.0 - 1e-12 <= rho <= 1.0 + 1e-12


def test_branched_rejects_bad_shapes():
    with pytest.raises(ValueError, match="2-D"):
        M.regret_ratio([1, 2, 3], [1, 2, 3])
    with pytest.raises(ValueError, match="same shape"):
        M.top1_agreement([[1, 2, 3]], [[1, 2]])


# ---------------------------------------------------------------------------------------------
# input handling shared by all
# ---------------------------------------------------------------------------------------------


def test_validation_messages():
    with pytest.raises(ValueError, match="same shape"):
        M.mse([1, 2], [1, 2, 3])
    with pytest.raises(ValueError, match="1-D"):
        M.spearman([[1, 2]], [[1, 2]])
    with pytest.raises(ValueError, match="empty"):
        M.mse([], [])
    with pytest.raises(ValueError, match="nan or inf"):
        M.r2([1.0, float("nan")], [1.0, 2.0])
    with pytest.raises(ValueError, match="boolean"):
        M.auroc([0.1, 0.2], ["yes", "no"])
    with pytest.raises(ValueError, match="boolean"):
        M.soft_opc([0.1, 0.2], [0.3, 1.0])


def test_accepts_torch_tensors():
    torch = pytest.importorskip("torch")
    pred = torch.tensor([1.0, 2.0, 4.0], requires_grad=True)
    target = torch.tensor([1.0, 2.0, 3.0])
    assert M.r2(pred, target) == pytest.approx(0.5)
    assert M.spearman(pred.to(torch.bfloat16), target) == pytest.approx(1.0)
    assert M.auroc(torch.tensor([0.1, 0.4, 0.35, 0.8]), torch.tensor([0, 0, 1, 1]).bool()) == 0.75
    assert M.regret_ratio(torch.eye(3), torch.eye(3)) == 0.0
    assert isinstance(M.mse(pred, target), float)


def test_pass_at_n_by_hand():
    from rerank.metrics import pass_at_n

    # 2 successes in 4 tries, n = 2: 1 - C(2,2)/C(4,2) = 1 - 1/6
    assert pass_at_n(2, 4, 2) == pytest.approx(5 / 6)
    assert pass_at_n(0, 4, 4) == 0.0
    assert pass_at_n(1, 4, 4) == 1.0
    assert pass_at_n(1, 4, 1) == pytest.approx(0.25)
    with pytest.raises(ValueError):
        pass_at_n(1, 4, 5)
