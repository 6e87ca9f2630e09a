"""The exact step likelihood agrees with ARGoS (and with our simulator), and the estimators run on real traces.

Ground truth: one complete ARGoS run of FSM 455 (foraging, 20 robots x 2500 steps, seed 1), written
by the trace-logging AutoMoDe build. Every checked step must have a positive probability under the
exact likelihood, and per (state, neighbours, ground) cell with at least MIN_CELL checked steps the
observed next-state counts must fit the table: a chi-square goodness-of-fit test per cell (expected
counts below 5 pooled) with p > 0.001 each, and Fisher's combination over the cells p > 0.01.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from estimators import estimate, list_estimators
from sim.fsm import parse_fsm, remove_state, transition_likelihood
from sim.trace import TraceSet, load_traces

DATA = Path(__file__).parent / "data"
MIN_CELL = 50


@pytest.fixture(scope="module")
def argos() -> TraceSet:
    return load_traces(DATA / "argos_455_seed1_objlog.txt.gz")


def cell_fit(traces: TraceSet) -> list[float]:
    """Chi-square p-values of observed next states against the exact table, per well-populated cell."""
    fsm = parse_fsm(traces.fsm)
    table = transition_likelihood(fsm, int(traces.neighbours.max()))
    c = traces.checked
    s, n, g, nxt = traces.state[c], traces.neighbours[c], traces.ground[c], traces.next_state[c]
    key = (s.astype(np.int64) * 256 + n) * 3 + g
    pvalues = []
    for k in np.unique(key):
        here = key == k
        if here.sum() < MIN_CELL:
            continue
        observed = np.bincount(nxt[here], minlength=fsm.n_states).astype(np.float64)
        expected = here.sum() * table[s[here][0], n[here][0], g[here][0]]
        assert observed[expected == 0].sum() == 0  # nothing impossible happens
        big = expected >= 5
        obs = np.r_[observed[big], observed[~big].sum()]
        exp = np.r_[expected[big], expected[~big].sum()]
        if exp[-1] == 0:
            obs, exp = obs[:-1], exp[:-1]
        if obs.size < 2:
            continue  # a deterministic cell: already checked above
        pvalues.append(float(stats.chisquare(obs, exp).pvalue))
    return pvalues


def test_every_checked_step_is_possible_under_the_exact_likelihood(argos):
    fsm = parse_fsm(argos.fsm)
    table = transition_likelihood(fsm, int(argos.neighbours.max()))
    c = argos.checked
    p = table[argos.state[c], argos.neighbours[c], argos.ground[c], argos.next_state[c]]
    assert c.sum() == 28547
    assert (p > 0).all()


def test_transition_frequencies_match_the_exact_table(argos):
    pvalues = cell_fit(argos)
    assert len(pvalues) >= 8
    assert min(pvalues) > 1e-3
    assert stats.combine_pvalues(pvalues, method="fisher").pvalue > 0.01


def test_every_estimator_runs_on_the_argos_run(argos):
    fsm = parse_fsm(argos.fsm)
    targets = [fsm] + [remove_state(fsm, k) for k in range(fsm.n_states)]
    for d in list_estimators():
        preds = estimate(d["name"], fsm, targets, argos)
        assert all(np.isfinite(p.value) for p in preds)
        if d["name"] in ("naive", "pwis", "ois", "dwis", "dois", "pdis", "cwpdis", "dawis", "ire"):
            assert preds[0].value == pytest.approx(47.0)
    # state 2 (repulsion) is never visited in this run: the literal WIS gives 47 * 4/5 at identity
    assert estimate("wis", fsm, [fsm], argos)[0].value == pytest.approx(47.0 * 4 / 5)
    assert estimate("wis", fsm, [fsm], argos, states="visited")[0].value == pytest.approx(47.0)


def test_our_simulator_agrees_with_the_exact_likelihood():
    runner = pytest.importorskip("sim.runner")
    fsm = parse_fsm((DATA / "chocolate_foraging_elites.txt").read_text().splitlines()[0])
    traces = runner.run_many(fsm, "foraging", [7, 8], steps=1000)
    table = transition_likelihood(fsm, int(traces.neighbours.max()))
    c = traces.checked
    p = table[traces.state[c], traces.neighbours[c], traces.ground[c], traces.next_state[c]]
    assert (p > 0).all()
    pvalues = cell_fit(traces)
    assert pvalues and min(pvalues) > 1e-3
    assert stats.combine_pvalues(pvalues, method="fisher").pvalue > 0.01
    for name in ("dwis", "pdis", "cwpdis"):
        assert estimate(name, fsm, [fsm], traces)[0].value == pytest.approx(traces.mean_score)
