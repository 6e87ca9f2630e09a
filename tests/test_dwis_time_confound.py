"""benchmarks/analyses/dwis_time_confound.py: the weighted record-time shift on hand-computed groups."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.analyses import dwis_time_confound as tc


def test_the_shift_is_the_weighted_less_the_plain_mean_time_averaged_over_groups_by_their_records():
    # group 0: records at t = 0, 10 with weights 1, 3: weighted mean 7.5, plain 5 -> +2.5 (2 records)
    # group 1: records at t = 4, 6, 8 with weights 1, 1, 1: no shift (3 records)
    # target 1: group 0 has no weight at all (left out), group 1 all weight on t = 8: +2
    t = np.array([0.0, 10.0, 4.0, 6.0, 8.0])
    with np.errstate(divide="ignore"):
        lw = np.log(np.array([[1.0, 0.0], [3.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 1.0]]))
    shift = tc.time_shift(lw, t, np.array([0, 2]), np.array([2, 3]))
    assert shift == pytest.approx([2.5 * 2 / 5, 2.0])
    # every weight equal: nothing moves
    assert tc.time_shift(np.zeros((5, 1)), t, np.array([0, 2]), np.array([2, 3])) == pytest.approx([0.0])


def test_quartiles_of_nothing_say_so():
    assert tc.quartiles([]) == "none"
    assert tc.quartiles([1.0, 2.0, 3.0], 1) == "+2.0 [+1.5, +2.5]"
