"""Hypothesis strategies for valid FSMs (shared by the parser and mutation tests)."""

from __future__ import annotations

from hypothesis import strategies as st

from sim.fsm import FSM, MAX_TRANSITIONS, Behaviour, Condition, State, Transition

_reals = st.floats(0, 1, allow_nan=False).map(lambda x: round(x, 2))


@st.composite
def transitions(draw, source: int, n_states: int) -> Transition:
    target = draw(st.integers(0, n_states - 1).filter(lambda t: t != source))
    condition = draw(st.sampled_from(list(Condition)))
    if condition in (Condition.NEIGHBOURS_COUNT, Condition.INVERTED_NEIGHBOURS_COUNT):
        return Transition(target, condition, float(draw(st.integers(1, 10))),
                          draw(st.floats(0, 20, allow_nan=False).map(lambda x: round(x, 2))))
    return Transition(target, condition, draw(_reals))


@st.composite
def states(draw, index: int, n_states: int, max_transitions: int = MAX_TRANSITIONS) -> State:
    behaviour = draw(st.sampled_from(list(Behaviour)))
    param = None
    if behaviour is Behaviour.EXPLORATION:
        param = draw(st.integers(1, 100))
    elif behaviour in (Behaviour.ATTRACTION, Behaviour.REPULSION):
        param = draw(st.floats(1, 5, allow_nan=False).map(lambda x: round(x, 2)))
    n_out = draw(st.integers(1, max_transitions)) if n_states > 1 else 0
    trs = tuple(draw(transitions(index, n_states)) for _ in range(n_out))
    return State(behaviour, param, trs)


@st.composite
def fsms(draw, max_states: int = 4) -> FSM:
    """Random FSMs in the irace domain (Vanilla/Chocolate), with or without an ID."""
    n = draw(st.integers(1, max_states))
    fsm_id = draw(st.none() | st.from_regex(r"[A-Za-z0-9_]{1,8}", fullmatch=True))
    return FSM(tuple(draw(states(i, n)) for i in range(n)), fsm_id)
