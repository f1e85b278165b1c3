"""rl.metrics: the regression, ranking and calibration measures, by hand and by property.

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

from rl import metrics as M

FAST = settings(max_examples=60, deadline=None)


def _no_warnings(fn, *args, **kwargs):
    """Call fn and fail on any warning it emits."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return fn(*args, **kwargs)


# ---------------------------------------------------------------------------------------------
# mse / r2
# ---------------------------------------------------------------------------------------------


def test_mse_hand():
    # errors 0, 1, 2 -> (0 + 1 + 4) / 3
    assert M.mse([1, 2, 3], [1, 1, 1]) == pytest.approx(5 / 3)
    assert M.mse([0.5], [0.5]) == 0.0


def test_r2_hand():
    # target mean 2: SS_tot = 1 + 0 + 1 = 2; SS_res = 0 + 0 + 1 = 1 -> 1 - 1/2
    assert M.r2([1, 2, 4], [1, 2, 3]) == pytest.approx(0.5)
    # predicting the mean: SS_res = SS_tot -> 0
    assert M.r2([2, 2, 2], [1, 2, 3]) == pytest.approx(0.0)
    # SS_res = 4 + 0 + 4 = 8 -> 1 - 8/2 = -3
    assert M.r2([3, 2, 1], [1, 2, 3]) == pytest.approx(-3.0)
    assert M.r2([1, 2, 3], [1, 2, 3]) == 1.0


def test_r2_constant_target_is_nan():
    assert math.isnan(_no_warnings(M.r2, [1.0, 2.0], [3.0, 3.0]))
    # nan even when the prediction is exact: SS_res = SS_tot = 0
    assert math.isnan(_no_warnings(M.r2, [3.0, 3.0], [3.0, 3.0]))
    assert math.isnan(_no_warnings(M.r2, [1.0], [2.0]))


# ---------------------------------------------------------------------------------------------
# spearman / kendall
# ---------------------------------------------------------------------------------------------


def test_spearman_hand_no_ties():
    # ranks pred (3,1,2) vs (1,2,3): d = (2,-1,-1), sum d^2 = 6 -> 1 - 6*6 / (3*(9-1)) = -0.5
    assert M.spearman([3, 1, 2], [1, 2, 3]) == pytest.approx(-0.5)


def test_spearman_hand_ties_average_ranks():
    # pred ranks (1, 2.5, 2.5, 4), target ranks (1, 2, 3, 4), both mean 2.5
    # deviations (-1.5, 0, 0, 1.5) and (-1.5, -0.5, 0.5, 1.5)
    # cov = 2.25 + 2.25 = 4.5; var_p = 4.5; var_t = 2.25+0.25+0.25+2.25 = 5
    # rho = 4.5 / sqrt(4.5 * 5) = sqrt(0.9)
    assert M.spearman([1, 2, 2, 3], [1, 2, 3, 4]) == pytest.approx(math.sqrt(0.9))


def test_spearman_ceiling_hand():
    # target (0,0,0,1): average ranks (2,2,2,4), a perfect ordering ranks (1,2,3,4); both mean 2.5
    # deviations (-.5,-.5,-.5,1.5) and (-1.5,-.5,.5,1.5): cov 3, var 3 and 5 -> 3 / sqrt(15)
    assert M.spearman_ceiling([0, 0, 0, 1]) == pytest.approx(3 / math.sqrt(15))
    assert M.spearman_ceiling([3, 1, 2]) == pytest.approx(1.0)  # no ties: a perfect ordering reaches 1
    assert math.isnan(M.spearman_ceiling([2, 2, 2]))
    # a prediction that orders the rows perfectly reaches exactly the ceiling, whatever its tie-breaking
    y = np.array([0, 0, 0.5, 0, 0.9, 0, 0.9])
    for tie_break in (np.arange(7), -np.arange(7)):
        assert M.spearman(y + 1e-6 * tie_break, y) == pytest.approx(M.spearman_ceiling(y))
    # and nothing beats it
    rng = np.random.default_rng(0)
    assert all(M.spearman(rng.normal(size=7), y) <= M.spearman_ceiling(y) + 1e-12 for _ in range(200))


def test_kendall_hand():
    # (3,1,2) vs (1,2,3): pairs (0,1) disc, (0,2) disc, (1,2) conc -> (1 - 2) / 3
    assert M.kendall([3, 1, 2], [1, 2, 3]) == pytest.approx(-1 / 3)


def test_kendall_tau_b_ties():
    # (1,2,2,3) vs (1,2,3,4): n0 = 6 pairs, one tied in pred (n1 = 1), none in target
    # the other 5 pairs are concordant -> tau_b = 5 / sqrt((6-1) * (6-0)) = 5 / sqrt(30)
    # (tau-a would give 5/6, so this tells the variants apart)
    assert M.kendall([1, 2, 2, 3], [1, 2, 3, 4]) == pytest.approx(5 / math.sqrt(30))


@pytest.mark.parametrize("fn", [M.spearman, M.kendall])
def test_correlation_constant_input_is_nan_without_warning(fn):
    assert math.isnan(_no_warnings(fn, [1.0, 1.0, 1.0], [1.0, 2.0, 3.0]))
    assert math.isnan(_no_warnings(fn, [1.0, 2.0, 3.0], [5.0, 5.0, 5.0]))
    assert math.isnan(_no_warnings(fn, [1.0], [2.0]))


@FAST
@given(st.lists(st.integers(-50, 50), min_size=2, max_size=30), st.data())
def test_spearman_invariant_to_monotone_transform(xs, data):
    x = np.array(xs, dtype=float)
    y = np.array(data.draw(st.lists(st.integers(-50, 50), min_size=len(xs), max_size=len(xs))))
    rho = M.spearman(x, y)
    tau = M.kendall(x, y)
    if np.all(x == x[0]) or np.all(y == y[0]):
        assert math.isnan(rho) and math.isnan(tau)
        return
    # exp(x / 50) is strictly increasing, so the ranks and both correlations are unchanged
    assert M.spearman(np.exp(x / 50), y) == pytest.approx(rho)
    assert M.kendall(np.exp(x / 50), y) == pytest.approx(tau)
    assert M.spearman(x, x) == pytest.approx(1.0)
    assert -1.0 - 1e-12 <= rho <= 1.0 + 1e-12
    assert M.kendall(x, y) == pytest.approx(M.kendall(y, x))


# ---------------------------------------------------------------------------------------------
# auroc
# ---------------------------------------------------------------------------------------------


def test_auroc_hand():
    # positives 0.35, 0.8; negatives 0.1, 0.4
    # (0.35>0.1)=1 (0.35>0.4)=0 (0.8>0.1)=1 (0.8>0.4)=1 -> 3/4
    assert M.auroc([0.1, 0.4, 0.35, 0.8], [0, 0, 1, 1]) == pytest.approx(0.75)


def test_auroc_ties_count_half():
    # positives 0.5, 0.9; negatives 0.5, 0.2
    # (0.5=0.5)=1/2 (0.5>0.2)=1 (0.9>0.5)=1 (0.9>0.2)=1 -> 3.5/4
    assert M.auroc([0.5, 0.5, 0.2, 0.9], [True, False, False, True]) == pytest.approx(0.875)
    # constant score: every pair tied -> 1/2
    assert M.auroc([0.3] * 5, [1, 0, 1, 0, 0]) == pytest.approx(0.5)


def test_auroc_single_class_is_nan():
    assert math.isnan(_no_warnings(M.auroc, [0.1, 0.2], [1, 1]))
    assert math.isnan(_no_warnings(M.auroc, [0.1, 0.2], [False, False]))


def _auroc_pairs(s, y):
    pos, neg = s[y], s[~y]
    wins = (pos[:, None] > neg[None, :]).sum() + 0.5 * (pos[:, None] == neg[None, :]).sum()
    return wins / (len(pos) * len(neg))


@FAST
@given(st.lists(st.tuples(st.integers(-5, 5), st.booleans()), min_size=2, max_size=40))
def test_auroc_properties(pairs):
    s = np.array([p[0] for p in pairs], dtype=float)
    y = np.array([p[1] for p in pairs])
    a = M.auroc(s, y)
    if y.all() or not y.any():
        assert math.isnan(a)
        return
    assert a == pytest.approx(_auroc_pairs(s, y))  # the definition, pair by pair
    assert a + M.auroc(-s, y) == pytest.approx(1.0)  # reversing the score mirrors the curve
    assert a + M.auroc(s, ~y) == pytest.approx(1.0)  # so does swapping the classes


# ---------------------------------------------------------------------------------------------
# calibration
# ---------------------------------------------------------------------------------------------


def test_calibration_curve_and_ece_hand():
    prob, label = [0.1, 0.2, 0.7, 0.9], [0, 1, 1, 1]
    # 2 bins: [0, .5) holds .1, .2 (mean .15, freq 1/2); [.5, 1] holds .7, .9 (mean .8, freq 1)
    c = M.calibration_curve(prob, label, n_bins=2)
    np.testing.assert_allclose(c.centres, [0.25, 0.75])
    np.testing.assert_allclose(c.predicted, [0.15, 0.8])
    np.testing.assert_allclose(c.observed, [0.5, 1.0])
    np.testing.assert_array_equal(c.counts, [2, 2])
    # ECE = 2/4 * |.15 - .5| + 2/4 * |.8 - 1| = .175 + .1
    assert M.ece(prob, label, n_bins=2) == pytest.approx(0.275)


def test_calibration_empty_bin_and_edges():
    # 4 bins of width .25: .1 .2 -> bin 0, bin 1 empty, .7 -> bin 2, .9 -> bin 3
    c = M.calibration_curve([0.1, 0.2, 0.7, 0.9], [0, 1, 1, 0], n_bins=4)
    np.testing.assert_array_equal(c.counts, [2, 0, 1, 1])
    assert math.isnan(c.predicted[1]) and math.isnan(c.observed[1])
    # ECE = .5*|.15-.5| + .25*|.7-1| + .25*|.9-0| = .175 + .075 + .225
    assert M.ece([0.1, 0.2, 0.7, 0.9], [0, 1, 1, 0], n_bins=4) == pytest.approx(0.475)
    # 1.0 falls in the last bin, 0.5 in the upper of two bins (bins are [lo, hi))
    c = M.calibration_curve([0.0, 0.5, 1.0], [0, 1, 1], n_bins=2)
    np.testing.assert_array_equal(c.counts, [1, 2])


def test_ece_perfect_and_worst():
    # prob .5 on two samples, one positive: |.5 - .5| = 0
    assert M.ece([0.5, 0.5], [0, 1]) == 0.0
    # confidently wrong: |1 - 0| and |0 - 1| -> 1
    assert M.ece([1.0, 0.0], [0, 1]) == pytest.approx(1.0)


@FAST
@given(st.lists(st.tuples(st.floats(0, 1), st.booleans()), min_size=1, max_size=50), st.integers(1, 15))
def test_ece_bounded_and_consistent_with_curve(pairs, n_bins):
    p = np.array([x[0] for x in pairs])
    y = np.array([x[1] for x in pairs])
    e = M.ece(p, y, n_bins)
    c = M.calibration_curve(p, y, n_bins)
    assert 0.0 <= e <= 1.0 + 1e-12
    assert c.counts.sum() == len(p)
    assert np.all(c.centres == (np.arange(n_bins) + 0.5) / n_bins)


def test_calibration_rejects_bad_input():
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        M.ece([0.2, 1.5], [0, 1])
    with pytest.raises(ValueError, match="n_bins"):
        M.ece([0.2, 0.5], [0, 1], n_bins=0)
    with pytest.raises(ValueError, match="boolean"):
        M.ece([0.2, 0.5], [0, 2])


# ---------------------------------------------------------------------------------------------
# soft_opc
# ---------------------------------------------------------------------------------------------


def test_soft_opc_hand():
    # successful: 2, 6 -> mean 4; all: (1+2+3+6)/4 = 3 -> 1
    assert M.soft_opc([1, 2, 3, 6], [0, 1, 0, 1]) == pytest.approx(1.0)
    # all successful -> 0; a critic that ranks successes lowest -> negative
    assert M.soft_opc([1, 2], [1, 1]) == 0.0
    assert M.soft_opc([5, 1, 1, 1], [0, 1, 1, 1]) == pytest.approx(1 - 2)


def test_soft_opc_no_success_is_nan():
    assert math.isnan(_no_warnings(M.soft_opc, [1.0, 2.0], [0, 0]))


# ---------------------------------------------------------------------------------------------
# wilson
# ---------------------------------------------------------------------------------------------


def test_return_calibration_by_hand():
    from rerank.metrics import return_calibration

    # two bins over [0, 1]: bin 0 holds preds 0, 0.2 (mean .1) with observed 0, 0 ; bin 1 holds .8, 1 (mean .9) with observed 1, 1
    out = return_calibration([0.0, 0.2, 0.8, 1.0], [0.0, 0.0, 1.0, 1.0], n_bins=2)
    assert out["counts"] == [2, 2]
    assert out["error"] == pytest.approx(0.5 * 0.1 + 0.5 * 0.1)
