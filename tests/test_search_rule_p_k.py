"""benchmarks/analyses/search_rule_p_k.py: p_k of an order with a group of ties, and its report from the committed
CSVs."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from benchmarks.analyses import search_rule_p_k as srp
from estimators import p_k
from optimizer.ranking import ranked_in_turns


def test_p_k_of_an_order_takes_a_random_subset_of_the_tied_group_in_expectation():
    J = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    tied = np.array([False, True, True, False, False])
    # top 3 of the order: targets 0 and 1 and 4; 1 is tied with 2, so one of {2, 3} at random beside 1 and 5
    assert srp.p_k_of_order(3.0, J, [0, 1, 4, 2, 3], tied, 3) == pytest.approx((3 - 5) / 3)
    # top 2: target 0 (J 1) and one of the tied {2, 3}: expected max 2.5
    assert srp.p_k_of_order(3.0, J, [0, 1, 4, 2, 3], tied, 2) == pytest.approx((3 - 2.5) / 3)
    # no tie in the top: the order alone
    assert srp.p_k_of_order(3.0, J, [3, 0, 1, 2, 4], tied, 2) == pytest.approx((3 - 4) / 3)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(0.5, 10), st.integers(-3, 3), st.booleans()), min_size=3, max_size=12),
       st.integers(1, 3))
def test_an_order_by_one_key_scores_as_estimators_p_k_of_that_key(targets, k):
    """A flat target's key is the neutral 0 of every one of them, so p_k of the key's values (ties broken at
    random in expectation) must equal p_k of the order the search takes, the flat targets one tie group."""
    J = np.array([t[0] for t in targets])
    tied = np.array([t[2] for t in targets])
    delta = np.array([0.0 if f else d + 0.5 * np.sign(d or 1) for _, d, f in targets])  # non-flat: never 0
    delta += 1e-3 * np.arange(delta.size) * ~tied  # distinct among the non-flat, so only the flat ones tie
    info = [{"delta": float(x)} for x in delta]
    order = ranked_in_turns(list(range(len(info))), info, ["estimate"])
    assert srp.p_k_of_order(2.0, J, order, tied, k) == pytest.approx(p_k(2.0, J, delta, k))


@pytest.mark.parametrize("mission", ["foraging", "aggregation", "shelter"])
def test_the_committed_report_is_what_the_committed_csv_gives(mission):
    committed = (srp.ROOT / "benchmarks/results" / f"search_rule_{mission}.txt").read_text().splitlines()
    rebuilt = srp.report(mission).splitlines()
    assert rebuilt[1:] == committed[1:]  # the first line holds the date
