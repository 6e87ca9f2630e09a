"""Coupled replay (sim.replay): a variant's run read off the current's trace is the simulated run, bit for bit."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import sim.behaviours
from optimizer.mutations import MutationContext, neighbourhood
from sim import simulate
from sim.engine import transition_draws
from sim.fsm import Condition, Transition, Variant, parse_fsm
from sim.replay import replay_variant
from tests.strategies import fsms

ELITE_947 = ("--nstates 3 --s0 0 --rwm0 15 --n0 4 --n0x0 1 --c0x0 4 --p0x0 9 --w0x0 3.03 --n0x1 1 --c0x1 3 "
             "--p0x1 1 --w0x1 3.88 --n0x2 1 --c0x2 5 --p0x2 0.65 --n0x3 1 --c0x3 2 --p0x3 0.13 --s1 1 --n1 1 "
             "--n1x0 1 --c1x0 4 --p1x0 6 --w1x0 2.09 --s2 0 --rwm2 53 --n2 4 --n2x0 0 --c2x0 0 --p2x0 0.35 "
             "--n2x1 0 --c2x1 1 --p2x1 0.82 --n2x2 1 --c2x2 3 --p2x2 6 --w2x2 5.73 --n2x3 0 --c2x3 2 --p2x3 0.42")
FIELDS = ("state", "next_state", "checked", "fired", "neighbours", "ground", "objective", "reward", "credit")


def assert_same_run(replayed, simulated):
    assert replayed.score == simulated.score
    for name in FIELDS:
        a, b = getattr(replayed, name), getattr(simulated, name)
        assert a.dtype == b.dtype and np.array_equal(a, b), name


def test_transition_draws_are_the_draws_the_simulator_uses(monkeypatch):
    seen = []
    original = sim.behaviours.sample_transitions

    def recording(cond, targets, state, neighbours, ground, rng):
        saved = rng.bit_generator.state
        seen.append((rng.random((len(state), cond.shape[-1])),
                     rng.random((len(state), cond.shape[-1]))))
        rng.bit_generator.state = saved  # the run goes on exactly as it would have
        return original(cond, targets, state, neighbours, ground, rng)

    monkeypatch.setattr(sim.behaviours, "sample_transitions", recording)
    for mission, robots in (("foraging", 20), ("shelter", 7)):
        seen.clear()
        simulate(ELITE_947, mission, 11, steps=50, robots=robots)
        success, keys = transition_draws(mission, 11, 50, robots)
        assert len(seen) == 50
        assert np.array_equal(np.stack([s for s, _ in seen]), success)
        assert np.array_equal(np.stack([k for _, k in seen]), keys)


@pytest.mark.parametrize("seed", [3, 4])
def test_every_replayed_neighbour_of_an_elite_is_its_simulated_run(seed):
    current = parse_fsm(ELITE_947)
    steps = 300
    trace = simulate(current, "foraging", seed, steps=steps).trace
    draws = transition_draws("foraging", seed, steps)
    variants = neighbourhood(current, np.random.default_rng(seed), 40, context=MutationContext(max_states=4))
    replayed = [(v, r) for v in variants if (r := replay_variant(trace, current, v, draws)) is not None]
    assert 5 <= len(replayed) < len(variants)  # the check is neither vacuous nor trivially "simulate"
    for v, r in replayed:
        assert_same_run(r, simulate(v.fsm, "foraging", seed, steps=steps).trace)


def _with_transition(fsm, state, transition):
    states = list(fsm.states)
    states[state] = dataclasses.replace(states[state], transitions=(*states[state].transitions, transition))
    return Variant.same_states(dataclasses.replace(fsm, states=tuple(states)))


def _with_param(fsm, state, param):
    states = list(fsm.states)
    states[state] = dataclasses.replace(states[state], param=param)
    return Variant.same_states(dataclasses.replace(fsm, states=tuple(states)))


def test_known_answers():
    current = parse_fsm("--nstates 2 --s0 0 --rwm0 5 --n0 1 --n0x0 0 --c0x0 5 --p0x0 0.05 --s1 1 --n1 1 "
                        "--n1x0 0 --c1x0 5 --p1x0 0.1")
    steps = 200
    trace = simulate(current, "foraging", 5, steps=steps).trace
    draws = transition_draws("foraging", 5, steps)
    never = _with_transition(current, 1, Transition(target=0, condition=Condition.FIXED_PROBABILITY, p=0.0))
    always = _with_transition(current, 0, Transition(target=1, condition=Condition.FIXED_PROBABILITY, p=1.0))
    assert_same_run(replay_variant(trace, current, never, draws), simulate(never.fsm, "foraging", 5, steps=steps).trace)
    assert replay_variant(trace, current, always, draws) is None  # the first checked tick already differs
    assert replay_variant(trace, current, _with_param(current, 0, 9.0), draws) is None  # a visited state acts anew
    assert replay_variant(trace, current, Variant.same_states(current), draws) is not None


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(fsm=fsms(), seed=st.integers(0, 2**32 - 1), pick=st.integers(0, 2**32 - 1))
def test_a_replay_is_never_wrong(fsm, seed, pick):
    _check_replays(fsm, seed, pick, steps=80, robots=6, mix="all", params=False)


def _check_replays(fsm, seed, pick, *, steps, robots, mix, params):
    """Every neighbour replay_variant reads off fsm's run of `seed` is the run the simulator gives."""
    trace = simulate(fsm, "aggregation", seed, steps=steps, robots=robots).trace
    draws = transition_draws("aggregation", seed, steps, robots)
    for v in neighbourhood(fsm, np.random.default_rng(pick), 6, mix=mix, context=MutationContext(max_states=4)):
        r = replay_variant(trace, fsm, v, draws, params=params)
        if r is not None:
            simulated = simulate(v.fsm, "aggregation", seed, steps=steps, robots=robots).trace
            assert_same_run(r, simulated)
            assert np.array_equal(r.param_used, simulated.param_used) and np.array_equal(r.turns, simulated.turns)


def test_a_trace_says_which_states_parameters_acted():
    walk = simulate("--nstates 1 --s0 0 --rwm0 20", "foraging", 3, steps=300).trace  # walls: turns begin
    still = simulate("--nstates 1 --s0 1", "foraging", 3, steps=50).trace
    alone = simulate("--nstates 1 --s0 4 --att0 3", "foraging", 3, steps=30, robots=1).trace  # no RaB sender
    crowd = simulate("--nstates 1 --s0 4 --att0 3", "aggregation", 3, steps=30).trace
    assert walk.param_used.tolist() == [True] and still.param_used.tolist() == [False]
    assert alone.param_used.tolist() == [False] and crowd.param_used.tolist() == [True]
    # one state: a robot never leaves it, so every turn ends and the robot stays, but the last ones of the run
    turns = walk.turns
    assert len(turns) > 20 and set(turns[:, 0]) == {0.0} and np.all((turns[:, 1] >= 0) & (turns[:, 1] < 1))
    stayed = turns[:, 3] == 2
    assert stayed.sum() >= len(turns) - walk.robots
    assert np.array_equal(turns[stayed, 2], np.maximum((turns[stayed, 1] * 20).astype(int), 1))
    assert still.turns.shape == (0, 4)


def test_a_walk_length_no_turn_lasted_long_enough_to_tell_replays_with_params():
    current = parse_fsm(ELITE_947)  # robots leave state 0 within a tick of any turn: its rwm never matters
    steps, seed = 400, 6  # a seed on which state 2's walk length acts (the last line)
    trace = simulate(current, "foraging", seed, steps=steps).trace
    draws = transition_draws("foraging", seed, steps)
    for rwm in (1, 61, 100):
        walk = _with_param(current, 0, rwm)
        assert replay_variant(trace, current, walk, draws) is None
        replayed, simulated = replay_variant(trace, current, walk, draws, params=True), \
            simulate(walk.fsm, "foraging", seed, steps=steps).trace
        assert_same_run(replayed, simulated)
        assert np.array_equal(replayed.turns, simulated.turns)  # how each turn ended, under the new length
    assert replay_variant(trace, current, _with_param(current, 2, 60), draws, params=True) is None  # it matters


def test_a_parameter_the_robots_cannot_tell_replays_with_params_only():
    current = parse_fsm("--nstates 2 --s0 4 --att0 2.3 --n0 1 --n0x0 0 --c0x0 5 --p0x0 0.05 --s1 0 --rwm1 5 "
                        "--n1 1 --n1x0 0 --c1x0 5 --p1x0 0.1")
    steps = 200
    trace = simulate(current, "aggregation", 5, steps=steps).trace
    draws = transition_draws("aggregation", 5, steps)
    same_module = _with_param(current, 0, 2.9)  # alpha is int(2.9) = 2, as for 2.3
    assert replay_variant(trace, current, same_module, draws) is None
    assert_same_run(replay_variant(trace, current, same_module, draws, params=True),
                    simulate(same_module.fsm, "aggregation", 5, steps=steps).trace)
    assert replay_variant(trace, current, _with_param(current, 0, 3.1), draws, params=True) is None  # alpha 3
    # a walk length where no turn began: one robot in an empty corner of the arena for 3 steps
    lone = simulate(current, "aggregation", 5, steps=3, robots=1).trace
    assert lone.param_used.tolist() == [False, False]
    longer = _with_param(current, 1, 50)
    assert_same_run(replay_variant(lone, current, longer, transition_draws("aggregation", 5, 3, 1), params=True),
                    simulate(longer.fsm, "aggregation", 5, steps=3, robots=1).trace)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(fsm=fsms(), seed=st.integers(0, 2**32 - 1), pick=st.integers(0, 2**32 - 1))
def test_a_replay_of_a_parameter_change_is_never_wrong(fsm, seed, pick):
    mix = {"change_behaviour_param": 3.0, "add_transition": 1.0, "change_condition_param": 1.0}
    _check_replays(fsm, seed, pick, steps=60, robots=4, mix=mix, params=True)


def test_param_used_survives_stacking_and_files(tmp_path):
    from sim.trace import TraceSet

    runs = [simulate(ELITE_947, "foraging", seed, steps=120).trace for seed in (1, 2)]
    stacked = TraceSet.from_traces(ELITE_947, "foraging", runs)
    stacked.save(tmp_path / "t.npz")
    loaded = TraceSet.load(tmp_path / "t.npz")
    for e, run in enumerate(runs):
        assert np.array_equal(loaded.run(e).param_used, run.param_used)
        assert np.array_equal(loaded.run(e).turns, run.turns) and len(run.turns) > 0
    unknown = TraceSet.from_traces(ELITE_947, "foraging", [runs[0], dataclasses.replace(runs[1], param_used=None,
                                                                                          turns=None)])
    assert unknown.param_used is None and unknown.run(0).param_used is None  # imported runs: unknown
    assert unknown.turns is None and unknown.run(0).turns is None
