"""Mutation operators and neighbourhoods of an FSM.

An operator is a function `(fsm, rng, context) -> Variant | None`: it returns the mutated FSM with
the map from the old states to the new ones (estimators need it when states are added, removed or
renumbered), or None when it does not apply. Every FSM an operator returns is a valid design:
at most `context.max_states` states, 1..4 transitions per state (when there are several states),
every state reachable from the initial state, parameters inside the irace domain.

Operators: `vary_params` (the thesis: perturb the two most active transitions), `remove_state`,
and the operator set of iterative improvement for AutoMoDe (Kuckling, Stutzle and Birattari 2020).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from sim.errors import PfsmError
from sim.fsm import (
    FSM,
    IRACE_MAX_STATES,
    IRACE_XI_RANGE,
    MAX_TRANSITIONS,
    Behaviour,
    Condition,
    State,
    Transition,
    Variant,
    condition_probability,
    emit_fsm,
    remove_state,
)
from sim.trace import TraceSet

_NEIGHBOUR_CONDITIONS = (Condition.NEIGHBOURS_COUNT, Condition.INVERTED_NEIGHBOURS_COUNT)


@dataclass(frozen=True)
class MutationContext:
    """What operators may look at besides the FSM: the design limits and the transitions' activity."""

    max_states: int = IRACE_MAX_STATES
    activity: npt.NDArray[np.int64] | None = None  # [state, j]: how often transition j fired in the traces
    #: [state, neighbours, ground]: checked steps per robot and run in the traces (`observation_counts`)
    observations: npt.NDArray[np.float64] | None = None
    sigma: float = 0.2  # std of the perturbation of a probability in `vary_params`
    #: False: a mutation keeping the states need not be a valid design (for a base outside the design
    #: space, e.g. an elite with an unreachable state, which the thesis's protocol mutates anyway)
    valid_only: bool = True


Operator = Callable[[FSM, np.random.Generator, MutationContext], "Variant | None"]


# ---------------------------------------------------------------------------------------------
# Helpers


def reachable(fsm: FSM) -> set[int]:
    """States reachable from the initial state through transitions."""
    seen, stack = {0}, [0]
    while stack:
        for tr in fsm.states[stack.pop()].transitions:
            if tr.target not in seen:
                seen.add(tr.target)
                stack.append(tr.target)
    return seen


def is_valid_design(fsm: FSM, max_states: int = IRACE_MAX_STATES) -> bool:
    """Inside the search space: state and transition counts, reachability (the domains are the parser's)."""
    n = fsm.n_states
    if not 1 <= n <= max_states:
        return False
    if n > 1 and any(not 1 <= len(s.transitions) <= MAX_TRANSITIONS for s in fsm.states):
        return False
    return len(reachable(fsm)) == n


def transition_activity(traces: TraceSet) -> npt.NDArray[np.int64]:
    """`A[state, j]`: how many times transition j of `state` fired over all runs and robots."""
    n_states = int(traces.state.max()) + 1
    fired = traces.fired >= 0
    counts = np.zeros((n_states, MAX_TRANSITIONS), dtype=np.int64)
    np.add.at(counts, (traces.state[fired].astype(np.int64), traces.fired[fired].astype(np.int64)), 1)
    return counts


def observation_counts(traces: TraceSet) -> npt.NDArray[np.float64]:
    """`O[state, n, ground]`: checked steps per robot and run on which a robot in `state` saw n neighbours
    and that ground (what decides whether a condition fires there)."""
    checked = traces.checked
    state = traces.state[checked].astype(np.int64)
    n = traces.neighbours[checked].astype(np.int64)
    g = traces.ground[checked].astype(np.int64)
    shape = (int(traces.state.max()) + 1, int(traces.neighbours.max()) + 1, 3)
    counts = np.bincount(np.ravel_multi_index((state, n, g), shape), minlength=int(np.prod(shape)))
    return counts.reshape(shape) / (traces.state.shape[0] * traces.state.shape[1])


def _round(x: float) -> float:
    return float(np.round(x, 2))  # irace writes reals with 2 decimals


def _random_param(behaviour: Behaviour, rng: np.random.Generator) -> float | None:
    if behaviour is Behaviour.EXPLORATION:
        return int(rng.integers(1, 101))
    if behaviour in (Behaviour.ATTRACTION, Behaviour.REPULSION):
        return _round(rng.uniform(1, 5))
    return None


def _random_condition(target: int, rng: np.random.Generator, condition: Condition | None = None) -> Transition:
    """A transition to `target` with random parameters (and a random condition type unless given)."""
    if condition is None:
        condition = Condition(int(rng.integers(len(Condition))))
    if condition in _NEIGHBOUR_CONDITIONS:
        lo, hi = IRACE_XI_RANGE
        return Transition(target, condition, float(rng.integers(int(lo), int(hi) + 1)), _round(rng.uniform(0, 20)))
    return Transition(target, condition, _round(rng.uniform(0, 1)))


def _set_state(fsm: FSM, i: int, state: State) -> FSM:
    return replace(fsm, states=fsm.states[:i] + (state,) + fsm.states[i + 1:])


def _set_transition(fsm: FSM, i: int, j: int, tr: Transition | None) -> FSM:
    """Replace transition j of state i (None: delete it)."""
    trs = list(fsm.states[i].transitions)
    if tr is None:
        del trs[j]
    else:
        trs[j] = tr
    return _set_state(fsm, i, replace(fsm.states[i], transitions=tuple(trs)))


def _transitions(fsm: FSM) -> list[tuple[int, int]]:
    return [(i, j) for i, s in enumerate(fsm.states) for j in range(len(s.transitions))]


def _pick(rng: np.random.Generator, items: list):
    return items[int(rng.integers(len(items)))]


def _random_transition(fsm: FSM, rng: np.random.Generator) -> tuple[int, int, Transition]:
    """A uniformly random transition (state i, index j, the transition); the FSM must have one."""
    i, j = _pick(rng, _transitions(fsm))
    return i, j, fsm.states[i].transitions[j]


def _same_states(fsm: FSM, new: FSM, label: str, ctx: MutationContext) -> Variant | None:
    if new == fsm or (ctx.valid_only and not is_valid_design(new, ctx.max_states)):
        return None
    return Variant(new, tuple(range(fsm.n_states)), label)


def _perturb(tr: Transition, rng: np.random.Generator, sigma: float) -> Transition:
    """A new value near the old one, clipped to the irace domain (never the same value)."""
    for _ in range(20):
        if tr.condition in _NEIGHBOUR_CONDITIONS:
            lo, hi = IRACE_XI_RANGE
            if rng.random() < 0.5:
                new = replace(tr, p=float(np.clip(int(tr.p) + rng.choice([-2, -1, 1, 2]), lo, hi)))
            else:
                new = replace(tr, w=_round(np.clip(tr.w + rng.normal(0, 20 * sigma), 0, 20)))
        else:
            new = replace(tr, p=_round(np.clip(tr.p + rng.normal(0, sigma), 0, 1)))
        if new != tr:
            return new
    return tr


# ---------------------------------------------------------------------------------------------
# Operators


def vary_params(fsm: FSM, rng: np.random.Generator, ctx: MutationContext) -> Variant | None:
    """The thesis's variation: perturb the parameters of the two most active transitions.

    Activity comes from the traces (`ctx.activity`); ties and missing activity are broken at
    random, so without traces two random transitions are perturbed.
    """
    pairs = _transitions(fsm)
    if not pairs:
        return None
    noise = rng.random(len(pairs))  # random tie-break
    act = ctx.activity
    score = [(act[i, j] if act is not None and i < act.shape[0] else 0, noise[k]) for k, (i, j) in enumerate(pairs)]
    order = sorted(range(len(pairs)), key=lambda k: score[k], reverse=True)
    new = fsm
    for k in order[:2]:
        i, j = pairs[k]
        new = _set_transition(new, i, j, _perturb(new.states[i].transitions[j], rng, ctx.sigma))
    return _same_states(fsm, new, "vary the two most active transitions", ctx)


def remove_a_state(fsm: FSM, rng: np.random.Generator, ctx: MutationContext) -> Variant | None:
    """Remove a random state whose removal leaves a valid design (reachability, >= 1 transition each)."""
    for k in rng.permutation(fsm.n_states) if fsm.n_states > 1 else []:
        variant = remove_state(fsm, int(k))
        if is_valid_design(variant.fsm, ctx.max_states):
            return variant
    return None


def add_state(fsm: FSM, rng: np.random.Generator, ctx: MutationContext) -> Variant | None:
    """Add a random state, entered from a random existing state (which has room for a transition)."""
    return _add_state(fsm, rng, ctx, cued=False)


#: `add_cued_state`'s cue: a robot of the source state meets it at least once per run on average, and
#: it fires on at most this share of the source's steps. Rarer entries never happen (a no-op); more
#: frequent ones take the robots off the source's behaviour for good. In foraging, behind a state of
#: elite 947, 300 new states drawn this way scored 28.3 on average against 20.2 for 300 random ones, and
#: fell below half the start's score in 30 % of the draws against 52 % (benchmarks/analyses/cued_states.py)
CUE_MAX_RATE = 0.1


def add_cued_state(fsm: FSM, rng: np.random.Generator, ctx: MutationContext) -> Variant | None:
    """`add_state` whose entry is an occasional cue of its source state, from the traces.

    The entry condition is redrawn until the current FSM's traces say that it would fire, in the
    source state, at least once per robot and run and on at most `CUE_MAX_RATE` of the steps:
    a new behaviour for an event the robots meet now and then. Without traces, as `add_state`.
    """
    return _add_state(fsm, rng, ctx, cued=ctx.observations is not None)


def add_cued_state_swap(fsm: FSM, rng: np.random.Generator, ctx: MutationContext) -> Variant | None:
    """`add_cued_state` from any state: a source with no room for one more transition (4) gets the entry in
    place of its least-fired transition (in the traces; the first of equals). From elite 947 the source the
    jumps came from, an exploration state, had all 4 transitions in 3 of 4 neighbourhoods of the default's
    searches that had room for a state, so `add_cued_state` could not draw it there. Not better: the searches
    reached the state cap sooner (benchmarks/search_efficiency.py, arm turns-swap). Without traces, as `add_state`."""
    if ctx.observations is None or ctx.activity is None:
        return _add_state(fsm, rng, ctx, cued=False)
    return _add_state(fsm, rng, ctx, cued=True, make_room=True)


def replace_with_cued_state(fsm: FSM, rng: np.random.Generator, ctx: MutationContext) -> Variant | None:
    """At the state cap, `remove_state` then `add_cued_state`: a random state (one whose removal leaves a valid
    design) makes way for a new state entered on a cue. With `--max-states` states no state can be added, and
    from elite 947 the default's searches spent 35 to 41 % of their neighbourhoods there, after a first new
    state had taken the last place (benchmarks/search_efficiency.py, arm turns-replace). Needs traces."""
    if fsm.n_states < ctx.max_states or ctx.observations is None:
        return None
    removed = remove_a_state(fsm, rng, ctx)
    if removed is None:
        return None
    k = removed.state_map.index(None)
    kept = [s for s in range(fsm.n_states) if s != k]
    rows = np.zeros((len(kept),) + ctx.observations.shape[1:])
    for new_index, s in enumerate(kept):
        if s < ctx.observations.shape[0]:
            rows[new_index] = ctx.observations[s]
    added = _add_state(removed.fsm, rng, replace(ctx, observations=rows, activity=None), cued=True)
    if added is None:
        return None
    return Variant(added.fsm, removed.state_map, f"remove state {k}, {added.label}")


def _entry_fits(tr: Transition, observed: npt.NDArray[np.float64]) -> bool:
    """Whether `tr` fires at least once per robot and run, on at most CUE_MAX_RATE of the steps observed."""
    n = np.arange(observed.shape[0])[:, None]
    g = np.arange(3)[None, :]
    entries = float((condition_probability(tr.condition, tr.p, tr.w, n, g) * observed).sum())
    return 1.0 <= entries <= CUE_MAX_RATE * float(observed.sum())


def _add_state(fsm: FSM, rng: np.random.Generator, ctx: MutationContext, *, cued: bool,
               make_room: bool = False) -> Variant | None:
    n = fsm.n_states
    sources = [i for i, s in enumerate(fsm.states) if make_room or len(s.transitions) < MAX_TRANSITIONS]
    if n >= ctx.max_states or not sources:
        return None
    behaviour = Behaviour(int(rng.integers(len(Behaviour))))
    out = (_random_condition(int(rng.integers(n)), rng),)
    new = replace(fsm, states=fsm.states + (State(behaviour, _random_param(behaviour, rng), out),))
    source = _pick(rng, sources)
    entry = _random_condition(n, rng)
    if cued:
        observed = ctx.observations[source] if source < ctx.observations.shape[0] else np.zeros((1, 3))
        for _ in range(50):
            if _entry_fits(entry, observed):
                break
            entry = _random_condition(n, rng)
        else:
            return None  # no occasional cue in this state (it is seldom visited, or its robots see one thing)
    label = f"add state {n} ({behaviour.name.lower()}) entered from state {source}"
    transitions = new.states[source].transitions
    if len(transitions) < MAX_TRANSITIONS:
        transitions = transitions + (entry,)
    else:
        fired = ctx.activity[source] if source < ctx.activity.shape[0] else np.zeros(MAX_TRANSITIONS)
        j = int(np.argmin(fired[:len(transitions)]))
        transitions = transitions[:j] + (entry,) + transitions[j + 1:]
        label += f" in place of its transition {j}"
    new = _set_state(new, source, replace(new.states[source], transitions=transitions))
    return _same_states(fsm, new, label, ctx)


def change_behaviour(fsm: FSM, rng: np.random.Generator, ctx: MutationContext) -> Variant | None:
    """Give a random state another behaviour (with a random parameter when it has one)."""
    i = int(rng.integers(fsm.n_states))
    old = fsm.states[i].behaviour
    behaviour = Behaviour(_pick(rng, [b for b in Behaviour if b is not old]))
    state = replace(fsm.states[i], behaviour=behaviour, param=_random_param(behaviour, rng))
    return _same_states(fsm, _set_state(fsm, i, state), f"state {i}: behaviour {behaviour.name.lower()}", ctx)


def change_behaviour_param(fsm: FSM, rng: np.random.Generator, ctx: MutationContext) -> Variant | None:
    """Draw a new parameter for a random state that has one (exploration, attraction, repulsion)."""
    choices = [i for i, s in enumerate(fsm.states) if s.param is not None]
    if not choices:
        return None
    i = _pick(rng, choices)
    state = fsm.states[i]
    for _ in range(20):
        param = _random_param(state.behaviour, rng)
        if param != state.param:
            break
    return _same_states(fsm, _set_state(fsm, i, replace(state, param=param)), f"state {i}: parameter {param}", ctx)


def add_transition(fsm: FSM, rng: np.random.Generator, ctx: MutationContext) -> Variant | None:
    """Add a random transition to a state that has fewer than 4."""
    sources = [i for i, s in enumerate(fsm.states) if len(s.transitions) < MAX_TRANSITIONS]
    if fsm.n_states < 2 or not sources:
        return None
    i = _pick(rng, sources)
    target = _pick(rng, [t for t in range(fsm.n_states) if t != i])
    state = fsm.states[i]
    new = _set_state(fsm, i, replace(state, transitions=state.transitions + (_random_condition(target, rng),)))
    return _same_states(fsm, new, f"add transition {i} -> {target}", ctx)


def remove_transition(fsm: FSM, rng: np.random.Generator, ctx: MutationContext) -> Variant | None:
    """Remove a random transition whose removal keeps every state reachable and with a transition."""
    for k in rng.permutation(len(_transitions(fsm))):
        i, j = _transitions(fsm)[k]
        variant = _same_states(fsm, _set_transition(fsm, i, j, None), f"remove transition {j} of state {i}", ctx)
        if variant is not None:
            return variant
    return None


def change_transition_end(fsm: FSM, rng: np.random.Generator, ctx: MutationContext) -> Variant | None:
    """Move a random transition's source or target to another state (keeping the design valid)."""
    pairs = _transitions(fsm)
    if fsm.n_states < 3 or not pairs:
        return None
    for k in rng.permutation(len(pairs)):
        i, j = pairs[k]
        tr = fsm.states[i].transitions[j]
        if rng.random() < 0.5:  # new target
            new = _set_transition(fsm, i, j, replace(tr, target=_pick(rng, [t for t in range(fsm.n_states)
                                                                             if t not in (i, tr.target)])))
            label = f"transition {j} of state {i}: target {new.states[i].transitions[j].target}"
        else:  # new source
            sources = [s for s in range(fsm.n_states) if s not in (i, tr.target)
                       and len(fsm.states[s].transitions) < MAX_TRANSITIONS]
            if not sources:
                continue
            s = _pick(rng, sources)
            new = _set_transition(fsm, i, j, None)
            new = _set_state(new, s, replace(new.states[s], transitions=new.states[s].transitions + (tr,)))
            label = f"transition {j} of state {i}: source {s}"
        variant = _same_states(fsm, new, label, ctx)
        if variant is not None:
            return variant
    return None


def change_condition(fsm: FSM, rng: np.random.Generator, ctx: MutationContext) -> Variant | None:
    """Give a random transition another condition type (with random parameters)."""
    if not _transitions(fsm):
        return None
    i, j, old = _random_transition(fsm, rng)
    for _ in range(20):
        tr = _random_condition(old.target, rng)
        if tr.condition != old.condition:
            break
    return _same_states(fsm, _set_transition(fsm, i, j, tr),
                        f"transition {j} of state {i}: condition {tr.condition.name.lower()}", ctx)


def change_condition_param(fsm: FSM, rng: np.random.Generator, ctx: MutationContext) -> Variant | None:
    """Draw new parameters for a random transition's condition (same type)."""
    if not _transitions(fsm):
        return None
    i, j, old = _random_transition(fsm, rng)
    for _ in range(20):
        tr = _random_condition(old.target, rng, old.condition)
        if tr != old:
            break
    return _same_states(fsm, _set_transition(fsm, i, j, tr), f"transition {j} of state {i}: new parameters", ctx)


def change_initial_state(fsm: FSM, rng: np.random.Generator, ctx: MutationContext) -> Variant | None:
    """Make another state the initial one: swap it with state 0 (AutoMoDe starts in state 0)."""
    if fsm.n_states < 2:
        return None
    for k in rng.permutation(np.arange(1, fsm.n_states)):
        k = int(k)
        perm = list(range(fsm.n_states))
        perm[0], perm[k] = k, 0  # new index of each old state
        states = [None] * fsm.n_states
        for old, state in enumerate(fsm.states):
            states[perm[old]] = replace(state, transitions=tuple(replace(tr, target=perm[tr.target])
                                                                 for tr in state.transitions))
        new = FSM(tuple(states))
        if is_valid_design(new, ctx.max_states):
            return Variant(new, tuple(perm), f"initial state {k}")
    return None


OPERATORS: dict[str, Operator] = {
    "vary_params": vary_params,
    "remove_state": remove_a_state,
    "add_state": add_state,
    "change_behaviour": change_behaviour,
    "change_behaviour_param": change_behaviour_param,
    "add_transition": add_transition,
    "remove_transition": remove_transition,
    "change_transition_end": change_transition_end,
    "change_condition": change_condition,
    "change_condition_param": change_condition_param,
    "change_initial_state": change_initial_state,
    "add_cued_state": add_cued_state,
    "add_cued_state_swap": add_cued_state_swap,
    "replace_with_cued_state": replace_with_cued_state,
}

#: Kuckling, Stutzle and Birattari's operators, in the order the mixes have always drawn them
_KUCKLING = ("remove_state", "add_state", "change_behaviour", "change_behaviour_param", "add_transition",
             "remove_transition", "change_transition_end", "change_condition", "change_condition_param",
             "change_initial_state")

def _with_new_state(operator: str) -> dict[str, float]:
    """The mix `all` with `operator` in place of `add_state`, in the same draw order."""
    return {(operator if name == "add_state" else name): 1.0 for name in ("vary_params", *_KUCKLING)}


#: Named operator mixes (operator -> weight).
MIXES: dict[str, dict[str, float]] = {
    "thesis-params": {"vary_params": 1.0},
    "thesis-removal": {"remove_state": 1.0},
    "kuckling": {name: 1.0 for name in _KUCKLING},
    "all": {name: 1.0 for name in ("vary_params", *_KUCKLING)},
    # every operator, add_state and change_behaviour drawn three times as often: in every mission of the
    # fourth full benchmark one of them bought the most fresh-seed score per run and both were in the top 5
    # (benchmarks/analyses/ranker_in_search.py, section 4)
    "structural": {name: 3.0 if name in ("add_state", "change_behaviour") else 1.0
                   for name in ("vary_params", *_KUCKLING)},
    # `all` with `add_cued_state` in place of `add_state` (benchmarks/search_efficiency.py, arm `cued`)
    "cued": _with_new_state("add_cued_state"),
    # every operator, both kinds of new state (benchmarks/search_efficiency.py, arm `cued-all`)
    "cued-all": {name: 1.0 for name in ("vary_params", *_KUCKLING, "add_cued_state")},
    # `cued` and `replace_with_cued_state`, for the FSMs at the state cap (arm `turns-replace`)
    "cued-replace": {**_with_new_state("add_cued_state"), "replace_with_cued_state": 1.0},
    # `cued` with `add_cued_state_swap` in place of `add_cued_state` (arm `turns-swap`)
    "cued-swap": _with_new_state("add_cued_state_swap"),
}


def operator_of(label: str) -> str:
    """The operator that made a neighbour, from its label (`neighbourhood` writes "operator: what it did")."""
    return label.split(":")[0]


def neighbourhood(
    fsm: FSM, rng: np.random.Generator, size: int = 30, *,
    mix: Mapping[str, float] | str = "all", context: MutationContext | None = None, max_tries: int | None = None,
) -> list[Variant]:
    """Draw up to `size` distinct neighbours (distinct canonical strings, none equal to `fsm`).

    Each draw picks an operator with probability proportional to its weight in `mix`. Fewer
    than `size` neighbours come back only when `max_tries` draws (default 50 x size) found no more.
    """
    ctx = context or MutationContext()
    weights = MIXES[mix] if isinstance(mix, str) and mix in MIXES else mix
    if isinstance(weights, str):
        raise PfsmError(f"unknown operator mix {weights!r}; known: {', '.join(MIXES)}")
    unknown = [name for name in weights if name not in OPERATORS]
    if unknown:
        raise PfsmError(f"unknown mutation operator(s) {unknown}; known: {', '.join(OPERATORS)}")
    names = [name for name, w in weights.items() if w > 0]
    if not names:
        raise PfsmError("the operator mix has no operator with a positive weight")
    p = np.array([weights[name] for name in names], dtype=float)
    p /= p.sum()
    base = replace(fsm, id=None)
    seen = {emit_fsm(base)}
    out: list[Variant] = []
    for _ in range(max_tries or 50 * size):
        if len(out) == size:
            break
        name = names[int(rng.choice(len(names), p=p))]
        variant = OPERATORS[name](base, rng, ctx)
        if variant is None:
            continue
        text = emit_fsm(variant.fsm)
        if text not in seen:
            seen.add(text)
            out.append(replace(variant, label=f"{name}: {variant.label}"))
    return out


def random_design(rng: np.random.Generator, max_states: int = IRACE_MAX_STATES) -> FSM:
    """A random valid design (irace domain): random states, 1..4 random transitions each, all reachable."""
    while True:
        n = int(rng.integers(1, max_states + 1))
        states = []
        for i in range(n):
            behaviour = Behaviour(int(rng.integers(len(Behaviour))))
            k = int(rng.integers(1, MAX_TRANSITIONS + 1)) if n > 1 else 0
            trs = tuple(_random_condition(_pick(rng, [t for t in range(n) if t != i]), rng) for _ in range(k))
            states.append(State(behaviour, _random_param(behaviour, rng), trs))
        fsm = FSM(tuple(states))
        if is_valid_design(fsm, max_states):
            return fsm
