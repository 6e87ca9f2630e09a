"""Scoring the estimators as the thesis does: NSE, Pearson, Spearman, p_k(N) with random and perfect rankings."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from estimators import EstimatorError, nse, p_k, p_k_perfect, p_k_random, pearson, spearman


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


def test_p_k_ties_keep_the_targets_order():
    assert p_k(J_ORIG, [10.0, 60.0], [5.0, 5.0], 1) == pytest.approx((40 - 10) / 40)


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
