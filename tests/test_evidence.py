"""Evidence classes of candidates: known answers, and the no-op claim checked against the simulator."""

from __future__ import annotations

import numpy as np

from estimators import improvement
from optimizer.evidence import INVISIBLE, NOOP, VISIBLE, classify, visited_states
from optimizer.mutations import OPERATORS, MutationContext, neighbourhood, random_design
from sim import run_many
from sim.fsm import Variant, emit_fsm, parse_fsm

# State 2 is entered only through a white-floor transition of state 1, and state 1 never: p = 0 from state 0.
FSM = parse_fsm("--nstates 3 --s0 0 --rwm0 20 --n0 1 --n0x0 1 --c0x0 5 --p0x0 0 --s1 1 --n1 1 --n1x0 1 --c1x0 2 "
                "--p1x0 0.5 --s2 2 --n2 1 --n2x0 0 --c2x0 5 --p2x0 0.5")
SEEDS = [3, 4, 5]


def _variant(text: str, state_map=(0, 1, 2)) -> Variant:
    return Variant(parse_fsm(text), tuple(state_map), "")


def test_known_answers():
    visited = {0}
    base = emit_fsm(FSM, with_id=False)
    # state 2's behaviour, state 1's transition: nobody is there
    assert classify(FSM, _variant(base.replace("--s2 2", "--s2 3")), visited) == NOOP
    assert classify(FSM, _variant(base.replace("--p1x0 0.5", "--p1x0 0.9")), visited) == NOOP
    # the visited state's transition: the weights see it; its behaviour or parameter: they cannot
    assert classify(FSM, _variant(base.replace("--p0x0 0", "--p0x0 0.3")), visited) == VISIBLE
    assert classify(FSM, _variant(base.replace("--rwm0 20", "--rwm0 30")), visited) == INVISIBLE
    assert classify(FSM, _variant(base.replace("--s0 0 --rwm0 20", "--s0 1")), visited) == INVISIBLE
    # another initial state: the robots start elsewhere
    swapped = OPERATORS["change_initial_state"](FSM, np.random.default_rng(0), MutationContext())
    assert classify(FSM, swapped, visited) == INVISIBLE
    # a new state entered from a visited one
    added = OPERATORS["add_state"](parse_fsm("--nstates 1 --s0 0 --rwm0 5"), np.random.default_rng(1),
                                   MutationContext())
    assert classify(parse_fsm("--nstates 1 --s0 0 --rwm0 5"), added, {0}) == INVISIBLE


def test_no_op_candidates_reproduce_the_current_runs_bit_for_bit():
    """The claim that makes skipping them exact: on the same seeds, a no-op's runs equal the current's."""
    rng = np.random.default_rng(12)
    checked = 0
    for _ in range(12):
        fsm = random_design(rng, 4)
        traces = run_many(fsm, "aggregation", SEEDS, steps=80, robots=6)
        visited = visited_states(traces)
        for v in neighbourhood(fsm, rng, 20):
            if classify(fsm, v, visited) == NOOP:
                other = run_many(v.fsm, "aggregation", SEEDS, steps=80, robots=6)
                assert np.array_equal(other.scores, traces.scores), v.label
                assert np.array_equal(other.objective, traces.objective), v.label
                checked += 1
    assert checked >= 5


def test_improvement_is_flat_for_an_invisible_change_and_paired_for_a_visible_one():
    fsm = parse_fsm("--nstates 2 --s0 0 --rwm0 5 --n0 1 --n0x0 0 --c0x0 5 --p0x0 0.05 --s1 1 --n1 1 --n1x0 0 "
                    "--c1x0 5 --p1x0 0.1")
    traces = run_many(fsm, "aggregation", list(range(6)), steps=200, robots=6)
    text = emit_fsm(fsm, with_id=False)
    invisible = _variant(text.replace("--rwm0 5", "--rwm0 50"), (0, 1))
    visible = _variant(text.replace("--p1x0 0.1", "--p1x0 0.6"), (0, 1))
    flat, seen = improvement("dwis", fsm, [invisible, visible], traces)
    assert flat.flat and flat.delta == 0.0 and flat.p_improve == 0.0 and flat.expected_gain == 0.0
    assert not seen.flat and seen.delta != 0.0 and 0.0 <= seen.p_improve <= 1.0
    assert seen.lower <= seen.delta + 1e-9 and seen.lower <= seen.upper and seen.expected_gain >= 0.0
