"""The PFSM model: grammar, validation, condition probabilities, exact likelihood, stepping rule."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from strategies import fsms

from sim.errors import FSMError
from sim.fsm import (
    FSM,
    Behaviour,
    Condition,
    State,
    Transition,
    condition_probability,
    condition_table,
    emit_fsm,
    first_fire_probabilities,
    parse_fsm,
    remove_state,
    sample_transitions,
    target_table,
    transition_likelihood,
)

DATA = Path(__file__).parent / "data"
REFERENCE_LINES = [line for name in ("chocolate_foraging_elites.txt", "chocolate_foraging_variants.txt")
                   for line in (DATA / name).read_text().splitlines() if line.strip()]


def test_there_are_28_reference_fsms():
    assert len(REFERENCE_LINES) == 28


@pytest.mark.parametrize("line", REFERENCE_LINES, ids=lambda s: s.split()[1])
def test_reference_fsms_parse_validate_and_round_trip(line):
    fsm = parse_fsm(line)
    assert fsm.id == line.split()[1]
    assert parse_fsm(emit_fsm(fsm)) == fsm
    # The canonical form of these irace strings is the string with single spaces.
    assert emit_fsm(fsm) == " ".join(line.split())
    assert emit_fsm(fsm, with_id=False) == " ".join(line.split()[2:])


def test_fsm_455_structure():
    fsm = parse_fsm(REFERENCE_LINES[0])
    assert fsm.n_states == 5
    assert fsm.states[0] == State(Behaviour.ATTRACTION, 4.47, (
        Transition(3, Condition.GRAY_FLOOR, 0.37),  # coded target 2 >= own index 0 -> 3
        Transition(1, Condition.GRAY_FLOOR, 0.83),
        Transition(1, Condition.BLACK_FLOOR, 0.6),
    ))
    # state 1: coded targets 3, 0, 1 -> real 4, 0, 2 (skip-own-index)
    assert [t.target for t in fsm.states[1].transitions] == [4, 0, 2]
    assert fsm.states[1].transitions[2] == Transition(2, Condition.NEIGHBOURS_COUNT, 8.0, 18.5)


@settings(max_examples=300, deadline=None)
@given(fsms(), st.sampled_from([" ", "  ", "\r\n", "\t", " \r\n "]))
def test_random_fsms_round_trip(fsm, separator):
    text = emit_fsm(fsm)
    assert parse_fsm(text, strict=True) == fsm
    assert parse_fsm(separator.join(text.split()) + separator) == fsm
    assert emit_fsm(parse_fsm(text)) == text


_JUNK = st.sampled_from(["", "-1", "7", "0.5", "1e400", "nan", "inf", "x", "--", "--s9", "--n0x7", "--w0x0",
                         "--fsm-config", "--nstates", "3.5", "--rwm0", "--att0", "1e3", "--p0x0", "-0"])


@st.composite
def corrupted(draw):
    tokens = emit_fsm(draw(fsms(max_states=5))).split()
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["delete", "duplicate", "replace", "insert", "swap", "truncate"]))
        i = draw(st.integers(0, max(len(tokens) - 1, 0)))
        if kind == "delete" and tokens:
            del tokens[i]
        elif kind == "duplicate" and tokens:
            tokens.insert(i, tokens[i])
        elif kind == "replace" and tokens:
            tokens[i] = draw(_JUNK | st.text(max_size=6))
        elif kind == "insert":
            tokens.insert(i, draw(_JUNK))
        elif kind == "swap" and len(tokens) > 1:
            j = draw(st.integers(0, len(tokens) - 1))
            tokens[i], tokens[j] = tokens[j], tokens[i]
        elif kind == "truncate":
            tokens = tokens[:i]
    return " ".join(tokens)


@settings(max_examples=1000, deadline=None)
@given(corrupted(), st.booleans())
def test_corrupted_strings_raise_only_fsm_error(text, strict):
    try:
        fsm = parse_fsm(text, strict=strict)
    except FSMError as exc:
        message = str(exc)
        assert message and "\n" not in message
        return
    assert parse_fsm(emit_fsm(fsm)) == fsm  # whatever is accepted is a valid FSM


@pytest.mark.parametrize("text, message", [
    ("", "empty FSM string"),
    ("   \r\n ", "empty FSM string"),
    ("--nstates 1 --s0 1 --foo 3", "--foo: unknown flag"),
    ("--nstates 1 --s0 1 --s0 2", "--s0: given twice with different values (1 and 2)"),
    ("--nstates 1", "--s0: missing flag"),
    ("--nstates 1 --s0 0", "--rwm0: missing flag"),
    ("--nstates 1 --s0 6", "--s0: behaviour of state 0 is 6, allowed range 0..5"),
    ("--nstates 1 --s0 0 --rwm0 101", "--rwm0: exploration parameter of state 0 is 101, allowed range 1..100"),
    ("--nstates 1 --s0 0 --rwm0 2.5", "--rwm0: value '2.5' must be an integer"),
    ("--nstates 1 --s0 4 --att0 0.5", "--att0: attraction parameter of state 0 is 0.5, allowed range 1..5"),
    ("--nstates 1 --s0 1 --att0 2", "--att0: parameter given for state 0, whose behaviour 1 (stop)"),
    ("--nstates 1 --s0 5 --rep0 2 --rwm0 3", "--rwm0: parameter given for state 0"),
    ("--nstates 2 --s0 1 --n0 1 --n0x0 1 --c0x0 5 --p0x0 0.5 --s1 1 --n1 1 --n1x0 0 --c1x0 5 --p1x0 .5",
     "--n0x0: target of transition 0 of state 0 is 1, allowed range 0..0"),
    ("--nstates 2 --s0 1 --n0 5 --s1 1 --n1 0", "--n0: number of transitions of state 0 is 5, allowed range 0..4"),
    ("--nstates 2 --s0 1 --n0 1 --n0x0 0 --c0x0 9 --p0x0 0.5 --s1 1 --n1 0",
     "--c0x0: condition type of transition 0 of state 0 is 9, allowed range 0..5"),
    ("--nstates 2 --s0 1 --n0 1 --n0x0 0 --c0x0 5 --p0x0 1.5 --s1 1 --n1 0",
     "--p0x0: beta of transition 0 of state 0 is 1.5, allowed range 0..1"),
    ("--nstates 2 --s0 1 --n0 1 --n0x0 0 --c0x0 5 --p0x0 0.5 --w0x0 3 --s1 1 --n1 0",
     "--w0x0: eta given for transition 0 of state 0, whose condition 5 (fixed_probability) has no eta"),
    ("--nstates 2 --s0 1 --n0 1 --n0x0 0 --c0x0 3 --p0x0 2 --s1 1 --n1 0", "--w0x0: missing flag"),
    ("--nstates 2 --s0 1 --n0 1 --n0x0 0 --c0x0 3 --p0x0 2 --w0x0 21 --s1 1 --n1 0",
     "--w0x0: eta of transition 0 of state 0 is 21, allowed range 0..20"),
    ("--nstates 2 --s0 1 --n0 1 --n0x0 0 --c0x0 5 --p0x0 nan --s1 1 --n1 0", "--p0x0: value 'nan' is not a finite"),
    ("--nstates 1 --s0 1 --n0 1", "--n0: number of transitions of state 0 is 1, allowed range 0..0"),
    ("--nstates 1 --s0 1 --n0 0 --n0x0 0", "--n0x0: unexpected flag"),
    ("--nstates 2 --s0 1 --s1 1 --n0 0", "--n0: outside the flags of state 0, which AutoMoDe reads from --s0 to --s1"),
    ("--nstates 2 --s1 1 --s0 1", "--s1: comes before --s0; AutoMoDe reads the states in order"),
    ("--nstates 2 --s0 1 --n0 2 --n0x1 0 --c0x1 5 --p0x1 0.3 --n0x0 0 --c0x0 5 --p0x0 0.3 --s1 1",
     "--n0x1: comes before --n0x0; AutoMoDe reads the transitions in order"),
    ("--nstates 2 --s0 1 --n0 1 --c0x0 5 --n0x0 0 --p0x0 0.3 --s1 1",
     "--c0x0: outside the flags of transition 0 of state 0, which AutoMoDe reads from --n0x0 to the end of state 0"),
    ("--nstates 2 --s0 1 --n0 1 --n0x0 0 --c0x0 5 --s1 1 --p0x0 0.3", "--p0x0: outside the flags of transition 0"),
    ("--nstates 2 --rwm0 3 --s0 0 --s1 1", "--rwm0: outside the flags of state 0"),
    ("--nstates 7 --s0 1", "--nstates: number of states is 7, allowed range 1..6"),
    ("--nstates 1 --s0", "--s0: flag without a value"),
    ("--nstates 1 --s0 --rwm0 3", "--s0: missing value (got flag --rwm0)"),
    ("--fsm-config", "--fsm-config: no FSM string after it"),
    ("--fsm-config 455", "--fsm-config 455: no FSM string after the ID"),
    ("automode_main -c x.argos --fsm-config", "--fsm-config: no FSM string after it"),
    ("nstates 1 --s0 1", "expected a --flag, got 'nstates'"),
    ("--nstates x --s0 1", "--nstates: value 'x' is not a number"),
])
def test_precise_errors(text, message):
    with pytest.raises(FSMError) as info:
        parse_fsm(text)
    assert str(info.value).startswith(message)


def test_strict_and_lenient_modes():
    five = REFERENCE_LINES[0]  # FSM 455 has 5 states (Chocolate-6S)
    with pytest.raises(FSMError, match="--nstates: number of states is 5, allowed range 1..4"):
        parse_fsm(five, strict=True)
    with pytest.raises(FSMError, match="--p0x0: xi of transition 0 of state 0 is 18, allowed range 1..10"):
        parse_fsm(REFERENCE_LINES[8], strict=True)  # 947ba pushes xi to 18
    with pytest.raises(FSMError, match="--n0: number of transitions of state 0 is 0, allowed range 1..4"):
        parse_fsm("--nstates 2 --s0 1 --n0 0 --s1 1 --n1 0", strict=True)
    with pytest.raises(FSMError, match="--n1: missing flag"):  # irace always writes --n<i>
        parse_fsm("--nstates 2 --s0 1 --n0 1 --n0x0 0 --c0x0 5 --p0x0 0.5 --s1 1", strict=True)
    big = FSM(tuple(State(Behaviour.STOP, None, (Transition((i + 1) % 8, Condition.FIXED_PROBABILITY, 0.5),))
                    for i in range(8)))
    with pytest.raises(FSMError, match="allowed range 1..6"):
        parse_fsm(emit_fsm(big))
    assert parse_fsm(emit_fsm(big), max_states=None) == big


def test_one_state_fsm_has_no_transition_flags():
    fsm = parse_fsm("--nstates 1 --s0 0 --rwm0 50")
    assert fsm == FSM((State(Behaviour.EXPLORATION, 50, ()),))
    assert emit_fsm(fsm) == "--nstates 1 --s0 0 --rwm0 50"


# ---------------------------------------------------------------------------------------------
# Condition probabilities


def test_floor_and_fixed_conditions():
    g = np.array([0, 1, 2])
    n = np.zeros(3)
    assert condition_probability(Condition.BLACK_FLOOR, 0.3, None, n, g).tolist() == [0.3, 0, 0]
    assert condition_probability(Condition.GRAY_FLOOR, 0.3, None, n, g).tolist() == [0, 0.3, 0]
    assert condition_probability(Condition.WHITE_FLOOR, 0.3, None, n, g).tolist() == [0, 0, 0.3]
    assert condition_probability(Condition.FIXED_PROBABILITY, 0.3, None, n, g).tolist() == [0.3] * 3


def test_neighbour_conditions_sigmoid_truncation_and_overflow():
    n = np.arange(0, 20)
    xi, eta = 3.9, 2.5  # xi truncated to 3, as AutoMoDe's unsigned int
    expected = 1 / (1 + np.exp(eta * (3 - n)))
    got = condition_probability(Condition.NEIGHBOURS_COUNT, xi, eta, n, 1)
    np.testing.assert_allclose(got, expected, rtol=1e-12)
    np.testing.assert_allclose(condition_probability(Condition.INVERTED_NEIGHBOURS_COUNT, xi, eta, n, 1),
                               1 - expected, rtol=1e-9, atol=1e-15)
    with np.errstate(over="raise"):  # eta (xi - n) up to +-2000: no overflow, exact limits
        steep = condition_probability(Condition.NEIGHBOURS_COUNT, 10, 200, np.array([0, 10, 20]), 1)
        inv = condition_probability(Condition.INVERTED_NEIGHBOURS_COUNT, 10, 200, np.array([0, 10, 20]), 1)
    assert steep.tolist() == [0.0, 0.5, 1.0]
    assert inv.tolist() == [1.0, 0.5, 0.0]


def _subset_formula(p: np.ndarray) -> np.ndarray:
    """automode-semantics.md 1.3 literally: sum over subsets S of the others."""
    m = len(p)
    out = np.zeros(m)
    for k in range(m):
        others = [j for j in range(m) if j != k]
        for size in range(m):
            for subset in itertools.combinations(others, size):
                coef = math.factorial(size) * math.factorial(m - 1 - size) / math.factorial(m)
                out[k] += p[k] * coef * np.prod([1 - p[j] for j in subset])
    return out


def _order_enumeration(p: np.ndarray) -> np.ndarray:
    """Average over every order of the first-success rule."""
    m = len(p)
    out = np.zeros(m)
    orders = list(itertools.permutations(range(m)))
    for order in orders:
        fail = 1.0
        for k in order:
            out[k] += fail * p[k] / len(orders)
            fail *= 1 - p[k]
    return out


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(0, 1, allow_nan=False), min_size=1, max_size=4))
def test_first_fire_probabilities_equal_the_subset_formula(ps):
    p = np.array(ps)
    got = first_fire_probabilities(p)
    np.testing.assert_allclose(got, _subset_formula(p), atol=1e-12)
    np.testing.assert_allclose(got, _order_enumeration(p), atol=1e-12)
    assert got.sum() + np.prod(1 - p) == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("line", REFERENCE_LINES[:8], ids=lambda s: s.split()[1])
def test_likelihood_rows_are_distributions(line):
    fsm = parse_fsm(line)
    table = transition_likelihood(fsm, 19)
    assert table.shape == (fsm.n_states, 20, 3, fsm.n_states)
    np.testing.assert_allclose(table.sum(axis=-1), 1.0, atol=1e-12)
    assert (table >= 0).all()
    cond = condition_table(fsm, 19)
    for s, state in enumerate(fsm.states):  # stay = product of the failures
        k = len(state.transitions)
        np.testing.assert_allclose(table[s, :, :, s], np.prod(1 - cond[s, :, :, :k], axis=-1), atol=1e-12)


def test_seed_likelihood_model():
    fsm = parse_fsm(REFERENCE_LINES[0])
    table = transition_likelihood(fsm, 19, model="seed")
    cond = condition_table(fsm, 19)
    # state 0: 3 transitions, two of them (0.83 gray, 0.6 black) lead to state 1
    np.testing.assert_allclose(table[0, :, :, 0], 1 / 3)
    np.testing.assert_allclose(table[0, :, :, 1], (cond[0, :, :, 1] + cond[0, :, :, 2]) / 3)
    np.testing.assert_allclose(table[0, :, :, 3], cond[0, :, :, 0] / 3)
    with pytest.raises(ValueError, match="unknown likelihood model"):
        transition_likelihood(fsm, 19, model="other")


# ---------------------------------------------------------------------------------------------
# Monte Carlo of the stepping rule against the exact likelihood

MC_FSM = parse_fsm(
    "--nstates 4 "
    "--s0 1 --n0 1 --n0x0 0 --c0x0 5 --p0x0 0.3 "  # 1 condition
    "--s1 1 --n1 2 --n1x0 0 --c1x0 5 --p1x0 0.6 --n1x1 2 --c1x1 3 --p1x1 3 --w1x1 1.5 "  # 2 conditions
    "--s2 1 --n2 3 --n2x0 0 --c2x0 1 --p2x0 0.9 --n2x1 1 --c2x1 5 --p2x1 0.5 --n2x2 0 --c2x2 4 --p2x2 2 --w2x2 4 "
    "--s3 1 --n3 4 --n3x0 0 --c3x0 5 --p3x0 0.7 --n3x1 1 --c3x1 5 --p3x1 0.4 --n3x2 2 --c3x2 1 --p3x2 0.95 "
    "--n3x3 2 --c3x3 3 --p3x3 1 --w3x3 20"
)


@pytest.mark.parametrize("state, neighbours, ground", [(0, 0, 1), (1, 2, 1), (1, 5, 0), (2, 2, 1), (2, 1, 2),
                                                       (3, 3, 1), (3, 0, 0)])
def test_monte_carlo_of_stepping_rule_matches_exact_likelihood(state, neighbours, ground):
    """200k draws; every next-state and fired-transition frequency within 5 binomial sigmas.

    With 5 sigmas the chance of a false failure over all cells of all cases is below 1e-5.
    """
    draws = 200_000
    rng = np.random.default_rng(1234 + state)
    cond, targets = condition_table(MC_FSM, 19), target_table(MC_FSM)
    s = np.full(draws, state)
    fired, nxt = sample_transitions(cond, targets, s, np.full(draws, neighbours), np.full(draws, ground), rng)
    exact_next = transition_likelihood(MC_FSM, 19)[state, neighbours, ground]
    k = len(MC_FSM.states[state].transitions)
    exact_fired = np.append(first_fire_probabilities(cond[state, neighbours, ground, :k]),
                            np.prod(1 - cond[state, neighbours, ground, :k]))
    for observed, exact in ((np.bincount(nxt, minlength=4) / draws, exact_next),
                            (np.bincount(np.where(fired < 0, k, fired), minlength=k + 1) / draws, exact_fired)):
        sigma = np.sqrt(exact * (1 - exact) / draws)
        assert np.all(np.abs(observed - exact) <= 5 * sigma + 1e-12), (observed, exact)
    assert np.all((fired < 0) == (nxt == state))  # no self-loops: staying means nothing fired


def test_sampler_with_probabilities_zero_and_one():
    fsm = parse_fsm("--nstates 3 --s0 1 --n0 2 --n0x0 0 --c0x0 5 --p0x0 0 --n0x1 1 --c0x1 5 --p0x1 1 "
                    "--s1 1 --n1 1 --n1x0 0 --c1x0 5 --p1x0 0 --s2 1 --n2 0")
    cond, targets = condition_table(fsm, 5), target_table(fsm)
    rng = np.random.default_rng(0)
    fired, nxt = sample_transitions(cond, targets, np.array([0] * 50 + [1] * 50 + [2] * 50),
                                    np.zeros(150, int), np.ones(150, int), rng)
    assert (nxt[:50] == 2).all() and (fired[:50] == 1).all()
    assert (nxt[50:100] == 1).all() and (fired[50:] == -1).all()
    assert (nxt[100:] == 2).all()


# ---------------------------------------------------------------------------------------------
# State removal


def test_remove_state_reindexes():
    fsm = parse_fsm(REFERENCE_LINES[0])  # 455: 5 states
    variant = remove_state(fsm, 1)
    assert variant.state_map == (0, None, 1, 2, 3)
    new = variant.fsm
    assert new.n_states == 4
    # state 0 had targets 3, 1, 1 -> keeps only the one to old 3 (now 2)
    assert [t.target for t in new.states[0].transitions] == [2]
    # old state 3 (stop) had targets 0, 0, 4 -> 0, 0, 3
    assert [t.target for t in new.states[2].transitions] == [0, 0, 3]
    assert parse_fsm(emit_fsm(new)) == new


def test_remove_initial_state_and_down_to_one_state():
    fsm = parse_fsm("--nstates 2 --s0 1 --n0 1 --n0x0 0 --c0x0 5 --p0x0 0.5 --s1 0 --rwm1 5 --n1 1 --n1x0 0 "
                    "--c1x0 5 --p1x0 0.5")
    variant = remove_state(fsm, 0)
    assert variant.state_map == (None, 0)
    assert variant.fsm == FSM((State(Behaviour.EXPLORATION, 5, ()),))
    assert emit_fsm(variant.fsm) == "--nstates 1 --s0 0 --rwm0 5"
    with pytest.raises(FSMError, match="cannot remove state 0 of an FSM with 1 state"):
        remove_state(variant.fsm, 0)
