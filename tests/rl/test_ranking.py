"""rl.ranking: the per-state bootstrap gives the generic bootstrap's intervals, from the same draws."""

import math

import numpy as np
import pytest

from rl.ranking import bootstrap_interval, ranking_intervals, regret_ratio, top1_agreement, within_state_spearman

FIGURES = {"within_state_spearman": within_state_spearman, "top1_agreement": top1_agreement, "regret_ratio": regret_ratio}


@pytest.mark.parametrize("noise", [0.3, 2.0])
def test_the_per_state_bootstrap_is_the_generic_one(noise):
    rng = np.random.default_rng(3)
    truth = rng.normal(size=(12, 6))
    pred = truth + noise * rng.normal(size=truth.shape)
    truth[0] = 2.0  # constant truth: skipped by the Spearman, zero random regret
    pred[1] = 0.5  # a critic with no preference at one state: rho 0
    fast = ranking_intervals(pred, truth, samples=300, seed=7)
    for key, fn in FIGURES.items():
        slow = bootstrap_interval((pred, truth), fn, samples=300, seed=7)
        assert fast[key] == pytest.approx(slow, abs=1e-12), key
        assert fast[key][0] <= fn(pred, truth) <= fast[key][1] or key == "top1_agreement"


def test_no_state_is_refused_and_all_constant_truth_gives_nan_intervals():
    with pytest.raises(ValueError, match="pred is empty"):
        ranking_intervals(np.zeros((0, 3)), np.zeros((0, 3)))
    flat = ranking_intervals(np.random.default_rng(0).normal(size=(4, 3)), np.ones((4, 3)), samples=50)
    assert all(math.isnan(v) for v in flat["within_state_spearman"] + flat["regret_ratio"])
