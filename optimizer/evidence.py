"""What a candidate changes, against what the current FSM's traces visit.

Three kinds of candidate, from the structure of the change and the states the traces occupy:

- `NOOP`: every state the change touches is one that no robot occupied in any run of the current
  FSM. The simulator draws the same random numbers whatever the unvisited states hold (fixed-shape
  draws per tick; a state's behaviour and transitions act only while a robot is in it), so on the
  search's seeds the candidate's runs are bit-identical to the current's: measuring it buys nothing.
- `INVISIBLE`: the change alters what a visited state *does* (behaviour or its parameter), the
  initial state, or opens a new state to visited ones. Importance weights reweight transition
  decisions only, so an IS estimator cannot see the effect.
- `VISIBLE`: the change alters only the transition structure of visited states (conditions,
  parameters, targets, added or removed transitions and states): the weights carry the evidence.

The search adds `TWIN` from the runs themselves: a candidate whose every run on the current seeds
is provably the current's (`sim.replay`: the same draws give the same decisions at every tick),
so racing it would copy the current's scores.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from sim.fsm import FSM, Variant
from sim.trace import TraceSet

NOOP, VISIBLE, INVISIBLE, TWIN = "noop", "visible", "invisible", "twin"


def visited_states(traces: TraceSet) -> set[int]:
    """States some robot occupied (or entered at the last step) in some run."""
    return {int(s) for s in np.union1d(np.unique(traces.state), np.unique(traces.next_state))}


def changed_states(fsm: FSM, variant: Variant) -> tuple[set[int], set[int]]:
    """States of `fsm` the variant changes: (any change, a change of behaviour or parameter).

    A state changes when it is removed, when its behaviour or parameter differs, or when its
    transitions differ once their targets are carried through the variant's state map.
    """
    m, new = variant.state_map, variant.fsm
    changed, acting = set(), set()
    for s, state in enumerate(fsm.states):
        if m[s] is None:
            changed.add(s)
            continue
        image = new.states[m[s]]
        if (image.behaviour, image.param) != (state.behaviour, state.param):
            changed.add(s)
            acting.add(s)
            continue
        carried = tuple(None if m[tr.target] is None else replace(tr, target=m[tr.target])
                        for tr in state.transitions)
        if carried != image.transitions:
            changed.add(s)
    return changed, acting


def classify(fsm: FSM, variant: Variant, visited: set[int]) -> str:
    """`NOOP`, `VISIBLE` or `INVISIBLE` (see the module docstring)."""
    m = variant.state_map
    if m[0] != 0:
        return INVISIBLE  # the robots start elsewhere
    changed, acting = changed_states(fsm, variant)
    touched = changed & visited
    if not touched:
        return NOOP
    if acting & visited:
        return INVISIBLE
    new_states = set(range(variant.fsm.n_states)) - {t for t in m if t is not None}
    for s in touched:
        if m[s] is not None and any(tr.target in new_states for tr in variant.fsm.states[m[s]].transitions):
            return INVISIBLE  # a visited state now leads into a state the traces know nothing of
    return VISIBLE
