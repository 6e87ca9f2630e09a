"""Statistical checks against a known answer: the synthetic world of `estimators._synthetic`.

There the sensor process depends only on the current behaviour module, so the true mean score of
a target is what simulating it gives. Ordinary IS (OIS, PDIS) must be unbiased: the estimate from
the behaviour's runs falls within 4 standard errors of the truth (the standard error from 20
disjoint batches of runs, plus the truth's own Monte Carlo error). The weighted ones (trajectory
WIS = P_WIS, CWPDIS) are consistent: their error shrinks as the data grows. Everything is seeded.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_estimators import THREE, subset_runs, with_p

from estimators import estimate
from estimators._synthetic import SyntheticEnv, simulate_synthetic, true_mean_score

STEPS = 20
# rewards only in exploration (a little) and phototaxis (more on white): the target stays longer in
# phototaxis (beta 0.2 -> 0.12) and leaves exploration for stop more often (0.1 -> 0.15)
_REWARD = np.zeros((6, 3))
_REWARD[0], _REWARD[2] = 0.05, (0.1, 0.2, 0.4)
ENV = SyntheticEnv(reward=_REWARD)
TARGET = with_p(with_p(THREE, 2, 0, 0.12), 0, 1, 0.15)
BATCHES = 20


def batched(name: str, traces, **options) -> tuple[float, float]:
    """(estimate on all runs, standard error from BATCHES disjoint batches of runs)."""
    full = estimate(name, THREE, [TARGET], traces, **options)[0].value
    parts = np.array_split(np.arange(traces.runs), BATCHES)
    values = [estimate(name, THREE, [TARGET], subset_runs(traces, p), **options)[0].value for p in parts]
    return full, float(np.std(values, ddof=1) / np.sqrt(BATCHES))


@pytest.fixture(scope="module")
def one_robot():
    truth = true_mean_score(TARGET, robots=1, steps=STEPS, runs=100000, seed=11, env=ENV)
    behaviour = simulate_synthetic(THREE, runs=20000, robots=1, steps=STEPS, seed=12, env=ENV)
    return truth, behaviour


@pytest.fixture(scope="module")
def five_robots():
    truth = true_mean_score(TARGET, robots=5, steps=STEPS, runs=20000, seed=21, env=ENV)
    behaviour = simulate_synthetic(THREE, runs=4000, robots=5, steps=STEPS, seed=22, env=ENV)
    return truth, behaviour


def test_the_target_really_differs(one_robot):
    """The tolerance of the unbiasedness tests is far tighter than the change: 'nothing changes' fails."""
    (truth, se_truth), behaviour = one_robot
    _, se = batched("ois", behaviour)
    assert abs(truth - behaviour.mean_score) > 8 * np.hypot(se, se_truth)


@pytest.mark.parametrize("name", ["ois", "pdis"])
def test_ordinary_is_is_unbiased_one_robot(one_robot, name):
    (truth, se_truth), behaviour = one_robot
    value, se = batched(name, behaviour)
    assert abs(value - truth) <= 4 * np.hypot(se, se_truth), (value, truth, se, se_truth)


@pytest.mark.parametrize("name", ["ois", "pdis"])
def test_ordinary_is_is_unbiased_with_credit(five_robots, name):
    (truth, se_truth), behaviour = five_robots
    value, se = batched(name, behaviour, reward="credit")
    assert abs(value - truth) <= 4 * np.hypot(se, se_truth), (value, truth, se, se_truth)


def test_pdis_window_covering_the_episode_is_pdis(one_robot):
    _, behaviour = one_robot
    a = estimate("pdis", THREE, [TARGET], behaviour)[0].value
    assert estimate("pdis", THREE, [TARGET], behaviour, window=STEPS)[0].value == pytest.approx(a)


@pytest.mark.parametrize("name", ["pwis", "cwpdis"])
def test_weighted_is_converges(one_robot, name):
    (truth, se_truth), behaviour = one_robot
    small = [abs(estimate(name, THREE, [TARGET], subset_runs(behaviour, np.arange(k, k + 30)))[0].value - truth)
             for k in range(0, 1200, 30)]
    value, se = batched(name, behaviour)
    assert abs(value - truth) <= 4 * np.hypot(se, se_truth) + 0.01 * truth, (value, truth, se)
    assert abs(value - truth) < np.mean(small) / 5  # 20000 runs beat 30 runs, on average


def test_bootstrap_interval_covers_the_truth_for_ois(one_robot):
    (truth, _), behaviour = one_robot
    pred = estimate("ois", THREE, [TARGET], behaviour, ci=True, n_boot=300, level=0.999, seed=3)[0]
    lo, hi = pred.interval
    assert lo <= truth <= hi


def test_swarm_reward_and_credit_agree_for_one_robot(one_robot):
    _, behaviour = one_robot
    small = subset_runs(behaviour, np.arange(300))
    for name in ("ois", "pdis", "cwpdis", "pwis"):
        a = estimate(name, THREE, [TARGET], small)[0].value
        b = estimate(name, THREE, [TARGET], small, reward="credit")[0].value
        assert a == pytest.approx(b)


def test_swarm_reward_with_several_robots_is_biased_towards_the_behaviour(five_robots):
    """A known limit of one-episode-per-robot: each robot's weight multiplies the whole swarm's F / N,
    so with N > 1 independent robots OIS estimates a mix of target and behaviour, not the target."""
    (truth, se_truth), behaviour = five_robots
    value, se = batched("ois", behaviour)
    assert behaviour.mean_score < value < truth - 4 * np.hypot(se, se_truth)
