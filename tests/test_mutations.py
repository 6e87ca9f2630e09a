"""Mutation operators: valid designs or None, correct state maps, distinct neighbourhoods."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from strategies import fsms

from optimizer.mutations import (
    CUE_MAX_RATE,
    MIXES,
    OPERATORS,
    MutationContext,
    add_cued_state,
    add_cued_state_swap,
    add_state,
    is_valid_design,
    neighbourhood,
    observation_counts,
    operator_of,
    reachable,
    replace_with_cued_state,
    transition_activity,
    vary_params,
)
from sim.errors import PfsmError
from sim.fsm import FSM, MAX_TRANSITIONS, Condition, condition_probability, emit_fsm, parse_fsm
from sim.trace import TraceSet

DATA = Path(__file__).parent / "data"
ELITES = [parse_fsm(line) for line in (DATA / "chocolate_foraging_elites.txt").read_text().splitlines()]

designs = fsms().filter(is_valid_design)


def _check_variant(fsm: FSM, variant, max_states: int = 4) -> None:
    new = variant.fsm
    assert new != fsm
    assert is_valid_design(new, max_states)
    assert parse_fsm(emit_fsm(new), strict=True) == new  # inside the irace domain
    assert len(variant.state_map) == fsm.n_states
    mapped = [m for m in variant.state_map if m is not None]
    assert len(set(mapped)) == len(mapped) and all(0 <= m < new.n_states for m in mapped)


@settings(max_examples=150, deadline=None)
@given(designs, st.sampled_from(sorted(OPERATORS)), st.integers(0, 2**32 - 1))
def test_every_operator_yields_a_valid_design_or_none(fsm, name, seed):
    variant = OPERATORS[name](fsm, np.random.default_rng(seed), MutationContext())
    if variant is not None:
        _check_variant(fsm, variant)


@settings(max_examples=100, deadline=None)
@given(designs, st.integers(0, 2**32 - 1))
def test_state_maps_preserve_behaviours(fsm, seed):
    """Operators that do not change behaviours map each surviving state onto an identical behaviour."""
    rng = np.random.default_rng(seed)
    for name in ("remove_state", "change_initial_state", "add_state", "add_transition", "vary_params"):
        variant = OPERATORS[name](fsm, rng, MutationContext())
        if variant is None:
            continue
        for old, new in enumerate(variant.state_map):
            if new is not None:
                assert variant.fsm.states[new].behaviour == fsm.states[old].behaviour
                assert variant.fsm.states[new].param == fsm.states[old].param


def test_removal_reindexes_transitions():
    fsm = parse_fsm("--nstates 3 --s0 1 --n0 2 --n0x0 0 --c0x0 5 --p0x0 0.1 --n0x1 1 --c0x1 5 --p0x1 0.2 "
                    "--s1 2 --n1 1 --n1x0 1 --c1x0 5 --p1x0 0.3 --s2 3 --n2 1 --n2x0 0 --c2x0 5 --p2x0 0.4")
    # remove state 1: state 0 keeps its transition to old 2 (now 1); state 2 (now 1) goes back to 0
    variant = OPERATORS["remove_state"](fsm, np.random.default_rng(3), MutationContext())
    assert variant is not None
    if variant.state_map == (0, None, 1):
        assert [(t.target, t.p) for t in variant.fsm.states[0].transitions] == [(1, 0.2)]
        assert [(t.target, t.p) for t in variant.fsm.states[1].transitions] == [(0, 0.4)]


def test_change_initial_state_permutes_targets():
    fsm = parse_fsm("--nstates 2 --s0 1 --n0 1 --n0x0 0 --c0x0 5 --p0x0 0.1 --s1 0 --rwm1 9 --n1 1 --n1x0 0 "
                    "--c1x0 2 --p1x0 0.7")
    variant = OPERATORS["change_initial_state"](fsm, np.random.default_rng(0), MutationContext())
    assert variant.state_map == (1, 0)
    assert variant.fsm.states[0].behaviour.name == "EXPLORATION"
    assert variant.fsm.states[0].transitions[0].target == 1 and variant.fsm.states[1].transitions[0].target == 0


def test_vary_params_perturbs_the_two_most_active_transitions():
    fsm = ELITES[1]  # 947: state 0 has 4 transitions, state 2 has 4
    activity = np.zeros((3, MAX_TRANSITIONS), dtype=np.int64)
    activity[2, 3] = 50
    activity[0, 1] = 20
    variant = vary_params(fsm, np.random.default_rng(1), MutationContext(activity=activity))
    changed = [(i, j) for i, s in enumerate(fsm.states) for j, tr in enumerate(s.transitions)
               if variant.fsm.states[i].transitions[j] != tr]
    assert changed == [(0, 1), (2, 3)]
    assert variant.state_map == (0, 1, 2)


def test_transition_activity_counts_fired_transitions():
    state = np.array([[[0, 0, 1, 1, 0]]], dtype=np.int8)
    fired = np.array([[[-1, 1, -1, 0, -1]]], dtype=np.int8)
    zeros = np.zeros_like(state)
    traces = TraceSet("x", "m", state, zeros, zeros.astype(bool), fired, zeros.astype(np.uint8),
                      zeros.astype(np.uint8), np.zeros(1))
    act = transition_activity(traces)
    assert act[0, 1] == 1 and act[1, 0] == 1 and act.sum() == 2


def test_observation_counts_per_robot_and_run():
    # 2 runs x 1 robot x 4 steps; step 0 of each run is an entry step (not checked)
    state = np.array([[[0, 0, 1, 1]], [[0, 1, 1, 1]]], dtype=np.int8)
    checked = np.array([[[False, True, False, True]], [[False, False, True, True]]])
    neighbours = np.array([[[0, 2, 0, 1]], [[0, 0, 1, 1]]], dtype=np.uint8)
    ground = np.array([[[1, 0, 1, 2]], [[1, 1, 2, 2]]], dtype=np.uint8)
    zeros = np.zeros_like(state)
    obs = observation_counts(TraceSet("x", "m", state, zeros, checked, zeros - 1, neighbours, ground, np.zeros(2)))
    assert obs.shape == (2, 3, 3)
    expected = np.zeros((2, 3, 3))
    expected[0, 2, 0] = 0.5  # state 0, 2 neighbours, black: once in 2 runs
    expected[1, 1, 2] = 1.5  # state 1, 1 neighbour, white: 3 times in 2 runs
    np.testing.assert_array_equal(obs, expected)


def _entry(variant) -> tuple[int, object]:
    """The source state and transition of the state `add_state` appended."""
    new = variant.fsm.n_states - 1
    (source, tr), = [(i, tr) for i, s in enumerate(variant.fsm.states[:-1]) for tr in s.transitions if tr.target == new]
    return source, tr


def _fires(tr, observed) -> float:
    n = np.arange(observed.shape[0])[:, None]
    return float((condition_probability(tr.condition, tr.p, tr.w, n, np.arange(3)[None, :]) * observed).sum())


@settings(max_examples=100, deadline=None)
@given(designs.filter(lambda f: f.n_states < 4), st.integers(0, 2**32 - 1))
def test_a_cued_state_is_entered_now_and_then_in_its_source(fsm, seed):
    rng = np.random.default_rng(seed)
    observations = rng.gamma(0.3, 40.0, size=(fsm.n_states, 6, 3))  # steps per robot and run, some near 0
    variant = add_cued_state(fsm, rng, MutationContext(observations=observations))
    if variant is None:
        return
    _check_variant(fsm, variant)
    source, tr = _entry(variant)
    entries = _fires(tr, observations[source])
    assert 1.0 <= entries <= CUE_MAX_RATE * observations[source].sum() + 1e-9


def test_cued_entries_known_answer():
    """A source whose robots see 900 gray and 30 black steps per run, alone: 1 to 93 entries a run."""
    fsm = parse_fsm("--nstates 2 --s0 0 --rwm0 10 --n0 1 --n0x0 0 --c0x0 5 --p0x0 0.1 "
                    "--s1 0 --rwm1 10 --n1 1 --n1x0 0 --c1x0 5 --p1x0 0.1")
    observations = np.zeros((2, 3, 3))
    observations[:, 0, int(Condition.GRAY_FLOOR)] = 900
    observations[:, 0, int(Condition.BLACK_FLOOR)] = 30
    rng = np.random.default_rng(3)
    entries = [_entry(v)[1] for v in (add_cued_state(fsm, rng, MutationContext(observations=observations))
                                      for _ in range(300)) if v is not None]
    kinds = {tr.condition for tr in entries}
    assert Condition.WHITE_FLOOR not in kinds  # never seen: never entered
    assert {Condition.BLACK_FLOOR, Condition.GRAY_FLOOR, Condition.FIXED_PROBABILITY} <= kinds
    assert all(tr.p >= 0.04 for tr in entries if tr.condition is Condition.BLACK_FLOOR)  # 30 p >= 1
    assert all(tr.p <= 0.10 for tr in entries if tr.condition in (Condition.GRAY_FLOOR, Condition.FIXED_PROBABILITY))


@pytest.mark.parametrize("seed", range(10))
def test_without_traces_a_cued_state_is_a_random_state(seed):
    fsm = ELITES[1]  # 947: its stop state has room
    assert add_cued_state(fsm, np.random.default_rng(seed), MutationContext()) == \
        add_state(fsm, np.random.default_rng(seed), MutationContext())


@settings(max_examples=100, deadline=None)
@given(designs.filter(lambda f: f.n_states < 4), st.integers(0, 2**32 - 1))
def test_a_swapped_cued_state_takes_the_least_fired_place_of_a_full_source(fsm, seed):
    """`add_cued_state_swap`: a valid design whose new state is entered on a cue; a source with room keeps all
    its transitions, a full one loses exactly its least-fired one (the first of equals) to the entry."""
    rng = np.random.default_rng(seed)
    observations = rng.gamma(0.3, 40.0, size=(fsm.n_states, 6, 3))
    activity = rng.integers(0, 3, size=(fsm.n_states, 4))
    variant = add_cued_state_swap(fsm, rng, MutationContext(observations=observations, activity=activity))
    if variant is None:
        return
    _check_variant(fsm, variant)
    source, tr = _entry(variant)
    assert 1.0 <= _fires(tr, observations[source]) <= CUE_MAX_RATE * observations[source].sum() + 1e-9
    old, new = fsm.states[source].transitions, variant.fsm.states[source].transitions
    if len(old) < 4:
        assert new == old + (tr,) and "in place of" not in variant.label
    else:
        j = int(np.argmin(activity[source]))
        assert new == old[:j] + (tr,) + old[j + 1:]
        assert variant.label.endswith(f"in place of its transition {j}")


def test_the_swap_reaches_the_full_exploration_state_of_elite_947():
    """947's exploration states 0 and 2 have 4 transitions each: `add_cued_state` only enters new states from the
    stop state 1, the swap from every state."""
    fsm = ELITES[1]
    observations = np.zeros((3, 3, 3))
    observations[:, 0, int(Condition.GRAY_FLOOR)] = 900
    observations[:, 0, int(Condition.BLACK_FLOOR)] = 30
    activity = np.array([[5, 0, 9, 9], [3, 0, 0, 0], [1, 1, 0, 4]])
    ctx = MutationContext(observations=observations, activity=activity)
    plain = {_entry(v)[0] for v in (add_cued_state(fsm, np.random.default_rng(s), ctx) for s in range(60)) if v}
    swapped = [v for v in (add_cued_state_swap(fsm, np.random.default_rng(s), ctx) for s in range(60)) if v]
    assert plain == {1}
    assert {_entry(v)[0] for v in swapped} == {0, 1, 2}
    for v in swapped:
        source, tr = _entry(v)
        if source != 1:
            j = {0: 1, 2: 2}[source]
            assert v.fsm.states[source].transitions[j] == tr and v.label.endswith(f"transition {j}")


@settings(max_examples=100, deadline=None)
@given(designs.filter(lambda f: f.n_states == 4), st.integers(0, 2**32 - 1))
def test_at_the_cap_a_state_makes_way_for_a_cued_one(fsm, seed):
    """`replace_with_cued_state`: one state removed (the map says which), a new one entered on a cue of its source
    as the source's robots met it in the current's traces; still 4 states, a valid design."""
    rng = np.random.default_rng(seed)
    observations = rng.gamma(0.3, 40.0, size=(fsm.n_states, 6, 3))
    variant = replace_with_cued_state(fsm, rng, MutationContext(observations=observations))
    if variant is None:
        return
    _check_variant(fsm, variant)
    assert variant.fsm.n_states == 4 and variant.state_map.count(None) == 1
    k = variant.state_map.index(None)
    assert variant.label.startswith(f"remove state {k}, add state 3 (")
    source, tr = _entry(variant)
    old_source = variant.state_map.index(source)
    assert 1.0 <= _fires(tr, observations[old_source]) <= CUE_MAX_RATE * observations[old_source].sum() + 1e-9
    assert replace_with_cued_state(ELITES[1], rng, MutationContext(observations=observations)) is None  # 3 states


def test_the_cued_mix_replaces_add_state():
    assert set(MIXES["cued"]) == set(MIXES["all"]) - {"add_state"} | {"add_cued_state"}
    assert "add_cued_state" not in MIXES["all"] and "add_cued_state" not in MIXES["kuckling"]
    assert set(MIXES["cued-all"]) == set(MIXES["all"]) | {"add_cued_state"}
    assert set(MIXES["cued-replace"]) == set(MIXES["cued"]) | {"replace_with_cued_state"}
    assert set(MIXES["cued-swap"]) == set(MIXES["cued"]) - {"add_cued_state"} | {"add_cued_state_swap"}


@pytest.mark.parametrize("mix", sorted(MIXES))
@pytest.mark.parametrize("fsm", ELITES[1:6], ids=lambda f: f.id)
def test_neighbourhoods_are_distinct_valid_and_deterministic(fsm, mix):
    a = neighbourhood(fsm, np.random.default_rng(7), 30, mix=mix)
    b = neighbourhood(fsm, np.random.default_rng(7), 30, mix=mix)
    assert [emit_fsm(v.fsm) for v in a] == [emit_fsm(v.fsm) for v in b]
    texts = {emit_fsm(v.fsm) for v in a}
    assert len(texts) == len(a) and emit_fsm(fsm, with_id=False) not in texts
    if mix != "thesis-removal":
        assert len(a) == 30
    else:
        assert 1 <= len(a) <= fsm.n_states
    for variant in a:
        _check_variant(fsm, variant)
        assert operator_of(variant.label) in OPERATORS


def test_structural_mix_draws_add_state_and_change_behaviour_three_times_as_often():
    # 11 operators: weight 3 + 3 of 9 + 3 + 3 = 40% of the draws (all: 2 of 11 = 18%)
    def share(mix: str) -> float:
        labels = [operator_of(v.label) for seed in range(20)
                  for v in neighbourhood(ELITES[1], np.random.default_rng(seed), 30, mix=mix)]
        return np.mean([label in ("add_state", "change_behaviour") for label in labels])

    assert 0.33 < share("structural") < 0.47
    assert 0.12 < share("all") < 0.26


def test_neighbourhood_bad_mix():
    with pytest.raises(PfsmError, match="unknown operator mix 'nope'"):
        neighbourhood(ELITES[1], np.random.default_rng(0), mix="nope")
    with pytest.raises(PfsmError, match="unknown mutation operator"):
        neighbourhood(ELITES[1], np.random.default_rng(0), mix={"fly": 1.0})
    with pytest.raises(PfsmError, match="no operator with a positive weight"):
        neighbourhood(ELITES[1], np.random.default_rng(0), mix={"add_state": 0})


def test_reachable():
    fsm = parse_fsm("--nstates 3 --s0 1 --n0 1 --n0x0 0 --c0x0 5 --p0x0 0.1 --s1 1 --n1 1 --n1x0 0 --c1x0 5 "
                    "--p1x0 0.1 --s2 1 --n2 1 --n2x0 0 --c2x0 5 --p2x0 0.1")
    assert reachable(fsm) == {0, 1}
    assert not is_valid_design(fsm)


@pytest.mark.parametrize("seed", range(20))
def test_random_design_is_valid(seed):
    from optimizer.mutations import random_design

    fsm = random_design(np.random.default_rng(seed))
    assert is_valid_design(fsm)
    assert parse_fsm(emit_fsm(fsm), strict=True) == fsm
