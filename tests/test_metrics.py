"""Scoring the estimators as the thesis does: NSE, Pearson, Spearman, p_k(N) with random and perfect rankings."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from estimators import (
    EstimatorError,
    denoised_means,
    group_bootstrap_interval,
    noise_ceiling_spearman,
    nse,
    p_k,
    p_k_noise_ceiling,
    p_k_perfect,
    p_k_random,
    pearson,
    spearman,
    within_spearman,
)


def test_nse():
    assert nse(10.0, 8.0) == pytest.approx(0.4)  # (10 - 8)^2 / 10
    assert nse(0.0, 3.0) == pytest.approx(9.0)  # J = 0: P^2
    assert nse(-1.0, 2.0) == pytest.approx(4.0)  # J <= 0: P^2
    np.testing.assert_allclose(nse([10, 0, 4], [8, 3, 4]), [0.4, 9.0, 0.0])


def test_correlations():
    J = [1.0, 2.0, 3.0, 4.0]
    assert pearson(J, [2.0, 4.0, 6.0, 8.0]) == pytest.approx(1.0)
    assert pearson(J, [4.0, 3.0, 2.0, 1.0]) == pytest.approx(-1.0)
    # monotone but not linear: Spearman 1, Pearson below 1
    assert spearman(J, [1.0, 10.0, 100.0, 1000.0]) == pytest.approx(1.0)
    assert pearson(J, [1.0, 10.0, 100.0, 1000.0]) < 0.9
    # hand value: x = (1, 2, 3), y = (1, 3, 2): r = (0 + 0 + 0 ... ) -> cov = 0.5, var = 1 -> 0.5
    assert pearson([1, 2, 3], [1, 3, 2]) == pytest.approx(0.5)
    assert spearman([1, 2, 3], [1, 3, 2]) == pytest.approx(0.5)
    assert math.isnan(pearson(J, [1.0, 1.0, 1.0, 1.0]))
    with pytest.raises(EstimatorError, match="3 measured scores but 2 predictions"):
        pearson([1, 2, 3], [1, 2])
    with pytest.raises(EstimatorError, match="at least 2"):
        spearman([1], [1])


J_ORIG = 40.0
MEASURED = np.array([30.0, 44.0, 38.0, 50.0, 20.0])
PREDICTED = np.array([35.0, 41.0, 45.0, 39.0, 10.0])  # ranking: 2, 1, 3, 0, 4


def test_p_k_by_hand():
    assert p_k(J_ORIG, MEASURED, PREDICTED, 1) == pytest.approx((40 - 38) / 40)
    assert p_k(J_ORIG, MEASURED, PREDICTED, 2) == pytest.approx((40 - 44) / 40)
    assert p_k(J_ORIG, MEASURED, PREDICTED, 3) == pytest.approx((40 - 50) / 40)
    assert p_k(J_ORIG, MEASURED, PREDICTED, 4) == pytest.approx((40 - 50) / 40)


def test_p_k_breaks_ties_at_random_in_expectation():
    # two tied targets for one place: either, with probability 1/2: (40 - (10 + 60) / 2) / 40, in either order
    assert p_k(J_ORIG, [10.0, 60.0], [5.0, 5.0], 1) == pytest.approx((40 - 35) / 40)
    assert p_k(J_ORIG, [60.0, 10.0], [5.0, 5.0], 1) == pytest.approx((40 - 35) / 40)
    # all tied: the random ranking, at every k
    for k in range(1, 6):
        assert p_k(J_ORIG, MEASURED, np.ones(5), k) == pytest.approx(p_k_random(J_ORIG, MEASURED, k))
    # 44 is ranked first alone; then two of the three tied (30, 50, 38) for the last place of k = 2: the max is
    # 50 with probability 1/3, else 44: (40 - (50 + 2 * 44) / 3) / 40
    assert p_k(J_ORIG, MEASURED, [3.0, 9.0, 3.0, 3.0, 1.0], 2) == pytest.approx((40 - 138 / 3) / 40)
    # k = 4 takes the whole tied group: 50 is in it
    assert p_k(J_ORIG, MEASURED, [3.0, 9.0, 3.0, 3.0, 1.0], 4) == pytest.approx((40 - 50) / 40)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 3), st.floats(1, 100)), min_size=1, max_size=6), st.integers(1, 6))
def test_p_k_with_ties_is_the_mean_over_every_way_of_breaking_them(pairs, k):
    predicted = np.array([float(p) for p, _ in pairs])
    measured = np.array([j for _, j in pairs])
    k = min(k, measured.size)
    # break the ties by every order of the targets: a stable sort by prediction, then the best of the top k
    orders = list(itertools.permutations(range(measured.size)))
    brute = np.mean([(J_ORIG - measured[list(order)][np.argsort(-predicted[list(order)], kind="stable")[:k]].max())
                     / J_ORIG for order in orders])
    assert p_k(J_ORIG, measured, predicted, k) == pytest.approx(brute)


def test_p_k_perfect():
    for k in range(1, 5):
        assert p_k_perfect(J_ORIG, MEASURED, k) == pytest.approx((40 - 50) / 40)
        assert p_k(J_ORIG, MEASURED, MEASURED, k) == pytest.approx(p_k_perfect(J_ORIG, MEASURED, k))


@pytest.mark.parametrize("k", [1, 2, 3, 4, 5])
def test_p_k_random_is_the_expectation_over_all_rankings(k):
    # every k-subset is equally likely to be the top k of a random ranking
    subsets = list(itertools.combinations(MEASURED, k))
    expected = np.mean([(J_ORIG - max(s)) / J_ORIG for s in subsets])
    assert p_k_random(J_ORIG, MEASURED, k) == pytest.approx(expected)
    perms = list(itertools.permutations(range(5)))
    by_ranking = np.mean([p_k(J_ORIG, MEASURED, -np.array(order, dtype=float), k) for order in perms])
    assert by_ranking == pytest.approx(expected)


def test_p_k_errors():
    with pytest.raises(EstimatorError, match="J_orig > 0"):
        p_k(0.0, MEASURED, PREDICTED, 1)
    with pytest.raises(EstimatorError, match="outside 1..5"):
        p_k_random(J_ORIG, MEASURED, 6)
    with pytest.raises(EstimatorError, match="outside"):
        p_k_perfect(J_ORIG, MEASURED, 0)


# Noise ceilings: two targets have closed forms. Measured means 0 and 2 with standard errors 1: the
# measured variance 2 less the noise's 1 leaves a true variance of 1, so the true means are
# 1 -+ sqrt(1/2) (difference sqrt 2); remeasured, their difference is normal with sd sqrt 2.
TWO, TWO_SE = np.array([0.0, 2.0]), np.array([1.0, 1.0])
TRUE_DIFF, DIFF_SD = math.sqrt(2.0), math.sqrt(2.0)


def test_denoised_means_by_hand():
    np.testing.assert_allclose(denoised_means(TWO, TWO_SE), [1 - math.sqrt(0.5), 1 + math.sqrt(0.5)])
    np.testing.assert_allclose(denoised_means(TWO, [0.0, 0.0]), TWO)  # no noise: the measured means
    np.testing.assert_allclose(denoised_means(TWO, [5.0, 5.0]), [1.0, 1.0])  # noise beyond the spread: all equal


def test_noise_ceiling_spearman_two_targets_is_the_chance_of_keeping_their_order():
    from scipy import stats

    # two targets' Spearman is +1 when the remeasured order is the true one, -1 otherwise
    expected = 2 * stats.norm.cdf(TRUE_DIFF / DIFF_SD) - 1  # 0.683
    ceiling, groups = noise_ceiling_spearman(TWO, TWO_SE, ["a", "a"], draws=40_000)
    assert groups == 1 and ceiling == pytest.approx(expected, abs=0.01)
    # on 4 times the runs the remeasured difference has half the sd; the true means stay those of the measurement
    more, _ = noise_ceiling_spearman(TWO, TWO_SE, ["a", "a"], draws=40_000, runs_factor=4)
    assert more == pytest.approx(2 * stats.norm.cdf(2 * TRUE_DIFF / DIFF_SD) - 1, abs=0.01)  # 0.954


def test_noise_ceiling_spearman_limits_and_groups():
    J = np.array([1.0, 5.0, 3.0, 10.0, 20.0, 30.0])
    g = ["a", "a", "a", "b", "b", "b"]
    assert noise_ceiling_spearman(J, np.zeros(6), g) == (1.0, 2)  # exact measurements: a perfect ranking
    assert noise_ceiling_spearman(J, np.full(6, 100.0), g) == (0.0, 2)  # pure noise: nothing to rank
    mixed, n = noise_ceiling_spearman(J, [0, 0, 0, 100, 100, 100], g)
    assert n == 2 and mixed == pytest.approx(0.5)  # the groups are averaged
    # the groups mean_within_spearman leaves out: measured values all equal, or one target
    undefined, n = noise_ceiling_spearman([1.0, 1.0, 2.0], [0.1] * 3, ["a", "a", "b"])
    assert math.isnan(undefined) and n == 0
    once = noise_ceiling_spearman(J, np.full(6, 1.0), g, seed=3)
    assert once == noise_ceiling_spearman(J, np.full(6, 1.0), g, seed=3) and 0 < once[0] < 1  # seeded


def test_p_k_noise_ceiling_two_targets_by_hand():
    from scipy import stats

    j0 = 1.0
    low, high = denoised_means(TWO, TWO_SE)
    random, oracle, perfect = p_k_noise_ceiling(j0, TWO, TWO_SE, 1, draws=100_000)
    assert random == pytest.approx((j0 - (low + high) / 2) / j0, abs=0.01)  # either target, half the time
    assert oracle == pytest.approx((j0 - high) / j0, abs=0.01)  # always the truly better one
    a = TRUE_DIFF / DIFF_SD  # E max of two normals (Clark 1961)
    e_max = high * stats.norm.cdf(a) + low * stats.norm.cdf(-a) + DIFF_SD * stats.norm.pdf(a)
    assert perfect == pytest.approx((j0 - e_max) / j0, abs=0.01)  # the luckiest draw: beyond the truth
    assert perfect < oracle < random


def test_p_k_noise_ceiling_without_noise_is_the_measured_rankings():
    for k in range(1, 5):
        random, oracle, perfect = p_k_noise_ceiling(J_ORIG, MEASURED, np.zeros(5), k, draws=10)
        assert random == pytest.approx(p_k_random(J_ORIG, MEASURED, k))
        assert oracle == perfect == pytest.approx(p_k_perfect(J_ORIG, MEASURED, k))
    with pytest.raises(EstimatorError, match="outside 1..5"):
        p_k_noise_ceiling(J_ORIG, MEASURED, np.zeros(5), 6)


def test_within_spearman_by_group():
    # group a ranked backwards (-1), b right (1), c flat measurements (undefined, left out)
    values = within_spearman([1, 2, 3, 1, 2, 5, 5], [3, 2, 1, 1, 2, 1, 2], list("aaabbcc"))
    assert values == {"a": pytest.approx(-1.0), "b": pytest.approx(1.0)}


def test_group_bootstrap_interval_by_hand():
    # equal groups: no spread; one group: no interval
    assert group_bootstrap_interval([0.4, 0.4, 0.4]) == (pytest.approx(0.4), pytest.approx(0.4))
    assert all(math.isnan(x) for x in group_bootstrap_interval([0.4]))
    # two groups -1 and 1: a resampled mean is -1 (1/4), 0 (1/2) or 1 (1/4): the 95% interval is [-1, 1]
    assert group_bootstrap_interval([-1.0, 1.0]) == (-1.0, 1.0)
    # and the 50% interval is [0, 0]
    assert group_bootstrap_interval([-1.0, 1.0], level=0.5) == (0.0, 0.0)
    # a statistic of several columns: the ratio of the column means, resampling whole rows
    rows = [[1.0, 2.0], [3.0, 6.0], [2.0, 4.0]]
    assert group_bootstrap_interval(rows, lambda a: a[:, 0].mean() / a[:, 1].mean()) == (0.5, 0.5)
    # many groups: the interval holds the mean and shrinks as 1 / sqrt(groups)
    x = np.random.default_rng(1).normal(size=400)
    low, high = group_bootstrap_interval(x)
    assert low < x.mean() < high and high - low == pytest.approx(2 * 1.96 * x.std() / 20, rel=0.1)
