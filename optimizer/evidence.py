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

from collections.abc import Callable, Container, Mapping
from dataclasses import replace
from typing import Any

import numpy as np

from sim.fsm import FSM, Variant, emit_fsm
from sim.trace import TraceSet

NOOP, VISIBLE, INVISIBLE, TWIN = "noop", "visible", "invisible", "twin"
DUPLICATE = "duplicate"  # an FSM already measured
FLAT = "flat"  # structurally visible, but the traces hold no evidence (the estimator's delta is 0 in every resample)
CLOSED = (DUPLICATE, NOOP, TWIN)  # racing these buys nothing: never simulated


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


def judge(fsm: FSM, variants: list[Variant], traces: TraceSet, known: Container[str],
          is_twin: Callable[[Variant], bool]) -> list[dict]:
    """Each candidate as the search logs it: its FSM text, label and evidence (`DUPLICATE` of a `known` FSM,
    `NOOP`, `TWIN` when `is_twin`, else `classify`'s)."""
    visited = visited_states(traces)
    info = []
    for v in variants:
        text = emit_fsm(v.fsm, with_id=False)
        evidence = DUPLICATE if text in known else classify(fsm, v, visited)
        if evidence not in (DUPLICATE, NOOP) and is_twin(v):
            evidence = TWIN  # the current's run on every seed: racing it would only copy its scores
        info.append({"fsm": text, "label": v.label, "evidence": evidence})
    return info


def predict_visible(info: list[dict], fsm: FSM, variants: list[Variant], traces: TraceSet, estimator: str,
                    options: Mapping[str, Any]) -> None:
    """Add the estimator's predicted gain over `fsm` (`estimators.improvement`) to every `VISIBLE` item of
    `judge`'s `info`, in place; one whose traces hold no evidence becomes `FLAT`."""
    from estimators import improvement

    visible = [i for i, item in enumerate(info) if item["evidence"] == VISIBLE]
    if not visible:
        return
    for i, imp in zip(visible, improvement(estimator, fsm, [variants[i] for i in visible], traces, **options),
                      strict=True):
        info[i].update(prediction=imp.value, delta=imp.delta, p_improve=imp.p_improve,
                       expected_gain=imp.expected_gain, lower=imp.lower, upper=imp.upper,
                       ess=None if imp.ess is None else float(imp.ess))
        if imp.flat:
            info[i]["evidence"] = FLAT
