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

With `params=True` a state the robots occupied may also change its parameter, when the robots
cannot tell: the same module as the simulator runs it (attraction 2.3 and 2.9 are both 2), or a
parameter that never acted in this run (`Trace.param_used`: no exploration turn began there, no
RaB vector reached attraction or repulsion), or an exploration walk length under which every
turn of the run in that state lasts as it did (`Trace.turns`: a turn lasts max(int(draw x rwm),
1) ticks; one the robot cut short by leaving need only last as long as it went on). Then the
state set the same wheels at every tick.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from sim.fsm import FSM, Behaviour, State, Variant, condition_table, state_index_map, target_table
from sim.trace import Trace


def _has_transitions(fsm: FSM) -> bool:
    return any(state.transitions for state in fsm.states)


def _acts_alike(old: State, new: State, s: int, trace: Trace, params: bool) -> bool:
    """Whether state s, which the robots occupied, sets the same wheels after the change (module docstring)."""
    if (new.behaviour, new.param) == (old.behaviour, old.param):
        return True
    if not params or new.behaviour is not old.behaviour:
        return False
    if new.module == old.module or (trace.param_used is not None and not trace.param_used[s]):
        return True
    if new.behaviour is Behaviour.EXPLORATION and trace.turns is not None:
        # a turn the robot stayed in the state after must last as long; one it left the state at the end
        # of, or during (or the run ended), at least as long as it went on
        mine = trace.turns[trace.turns[:, 0] == s]
        lasts = _turn_length(mine, new.module[1])
        return bool(np.all(np.where(mine[:, 3] == 2.0, lasts == mine[:, 2], lasts >= mine[:, 2])))
    return False


def _turn_length(turns: npt.NDArray[np.float64], rwm: int) -> npt.NDArray[np.int64]:
    """Ticks each turn lasts with walk length rwm: max(int(draw x rwm), 1), as `sim._kernels.behave` turns."""
    return np.maximum((turns[:, 1] * rwm).astype(np.int64), 1)


def replay_variant(trace: Trace, current: FSM, variant: Variant,
                   draws: tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]], *,
                   params: bool = False) -> Trace | None:
    """The variant's trace on `trace`'s seed if its run is provably the current's (relabelled), else None.

    `draws` is `transition_draws` of that seed, mission, length and robot count; `params`: see the
    module docstring.
    """
    m, new = variant.state_map, variant.fsm
    if m[0] != 0:
        return None  # the robots start in another state
    st, nx, checked = trace.state, trace.next_state, trace.checked
    for s in np.union1d(np.unique(st), np.unique(nx)):
        image = m[s]
        if image is None or not _acts_alike(current.states[s], new.states[image], int(s), trace, params):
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
    used, turns = trace.param_used, trace.turns
    if used is not None:  # the variant's states: the images of the current's, the new ones never occupied
        mapped = np.zeros(new.n_states, dtype=np.bool_)
        for s, image in enumerate(m):
            if image is not None:
                mapped[image] = used[s]
        used = mapped
    if turns is not None:  # every turn was in an occupied state, which has an image
        turns = turns.copy()
        for s in np.unique(turns[:, 0]).astype(np.int64):  # how a turn of a new walk length ends
            image = new.states[m[s]]
            if image.behaviour is Behaviour.EXPLORATION and image.param != current.states[s].param:
                mine = (turns[:, 0] == s) & (turns[:, 3] != 2.0)
                turns[mine, 3] = _turn_length(turns[mine], image.module[1]) == turns[mine, 2]
        turns[:, 0] = relabel[turns[:, 0].astype(np.int64)]
    return Trace(state=state.astype(np.int8), next_state=next_state.astype(np.int8), checked=checked,
                 fired=fired.astype(np.int8), neighbours=trace.neighbours, ground=trace.ground, score=trace.score,
                 objective=trace.objective, reward=trace.reward, credit=trace.credit, poses=trace.poses,
                 seed=trace.seed, param_used=used, turns=turns)
