"""Coupled replay: a variant's run on a seed, read off the current FSM's trace of that seed when provably the same.

A run's random numbers come in an order that does not depend on the FSM
(`sim.engine.transition_draws`). Take a variant that keeps the initial state and the behaviour
and parameter of every state the robots occupied. Fed the same draws, it makes the same
decision as the current FSM at every tick where its own transitions pick the same next state.
If that holds at every tick of every robot, the robots sense and move exactly as before: the
variant's run is the current's with its states relabelled, bit for bit, and needs no
simulation. After the first tick where one robot's next state differs nothing is known, and the
run must be simulated. Every decision is checked at once: up to the first difference the
variant's states are the relabelled current ones, so a single mismatch anywhere means "simulate".
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from sim.fsm import FSM, Variant, condition_table, state_index_map, target_table
from sim.trace import Trace


def _has_transitions(fsm: FSM) -> bool:
    return any(state.transitions for state in fsm.states)


def replay_variant(trace: Trace, current: FSM, variant: Variant,
                   draws: tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]) -> Trace | None:
    """The variant's trace on `trace`'s seed if its run is provably the current's (relabelled), else None.

    `draws` is `transition_draws` of that seed, mission, length and robot count.
    """
    m, new = variant.state_map, variant.fsm
    if m[0] != 0:
        return None  # the robots start in another state
    st, nx, checked = trace.state, trace.next_state, trace.checked
    for s in np.union1d(np.unique(st), np.unique(nx)):
        image = m[s]
        if image is None or (new.states[image].behaviour, new.states[image].param) != (
                current.states[s].behaviour, current.states[s].param):
            return None  # a state the robots occupy is gone or acts differently
    relabel = state_index_map(m)
    state, next_state = relabel[st], relabel[nx]
    if _has_transitions(current) != _has_transitions(new):
        return None  # the draw streams differ: an FSM without transitions draws no transition blocks
    if _has_transitions(new):
        robots = st.shape[0]
        success_u, key_u = (d.transpose(1, 0, 2) for d in draws)  # (robots, steps, MAX_TRANSITIONS)
        p = condition_table(new, max(robots - 1, 0))[state, trace.neighbours, trace.ground]
        success = success_u < p
        first = np.argmin(np.where(success, key_u, 2.0), axis=-1)
        fired = np.where(success.any(axis=-1) & checked, first, -1)
        decided = np.where(fired >= 0, target_table(new)[state, np.maximum(fired, 0)], state)
    else:
        fired, decided = np.full_like(state, -1), state
    if not np.array_equal(decided, next_state):
        return None
    return Trace(state=state.astype(np.int8), next_state=next_state.astype(np.int8), checked=checked,
                 fired=fired.astype(np.int8), neighbours=trace.neighbours, ground=trace.ground, score=trace.score,
                 objective=trace.objective, reward=trace.reward, credit=trace.credit, poses=trace.poses,
                 seed=trace.seed)
