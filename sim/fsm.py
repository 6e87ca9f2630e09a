"""The PFSM model of AutoMoDe: grammar, validation, condition probabilities, exact step likelihood.

Pure numpy (no pymunk), so the estimators can use it on ARGoS traces without the simulator.
Semantics: automode-semantics.md section 1 (kept in the repository as docs/fsm.md).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy.special import expit

from sim.errors import FSMError

MAX_TRANSITIONS = 4  # per state, in every AutoMoDe variant
IRACE_MAX_STATES = 4  # Vanilla / Chocolate (strict mode)
DEFAULT_MAX_STATES = 6  # Chocolate-6S, which produced the seed-era FSMs (FSM 455 has 5 states)


class Behaviour(IntEnum):
    """Behaviour modules of RM 1.2, with AutoMoDe's numeric codes (`--s<i>`)."""

    EXPLORATION = 0
    STOP = 1
    PHOTOTAXIS = 2
    ANTI_PHOTOTAXIS = 3
    ATTRACTION = 4
    REPULSION = 5


class Condition(IntEnum):
    """Transition conditions, with AutoMoDe's numeric codes (`--c<i>x<j>`)."""

    BLACK_FLOOR = 0
    GRAY_FLOOR = 1
    WHITE_FLOOR = 2
    NEIGHBOURS_COUNT = 3
    INVERTED_NEIGHBOURS_COUNT = 4
    FIXED_PROBABILITY = 5


class Ground(IntEnum):
    """Ground class seen by the conditions (same codes as the floor conditions)."""

    BLACK = 0
    GRAY = 1
    WHITE = 2


# The behaviour parameter flag of each behaviour, its domain and its type.
_BEHAVIOUR_PARAM: dict[Behaviour, tuple[str, float, float, type]] = {
    Behaviour.EXPLORATION: ("rwm", 1, 100, int),
    Behaviour.ATTRACTION: ("att", 1, 5, float),
    Behaviour.REPULSION: ("rep", 1, 5, float),
}
_NEIGHBOUR_CONDITIONS = (Condition.NEIGHBOURS_COUNT, Condition.INVERTED_NEIGHBOURS_COUNT)
BETA_RANGE = (0.0, 1.0)
XI_RANGE = (0.0, 20.0)  # AutoMoDe takes any unsigned int; the reference variants use up to 20
IRACE_XI_RANGE = (1.0, 10.0)  # strict mode
ETA_RANGE = (0.0, 20.0)


@dataclass(frozen=True)
class Transition:
    """One outgoing transition: real target index, condition, and its parameters.

    `p` is beta (a probability) for floor and fixed-probability conditions and xi (the
    neighbour threshold) for the neighbour conditions; `w` is eta (the sigmoid steepness),
    present only for the neighbour conditions.
    """

    target: int
    condition: Condition
    p: float
    w: float | None = None


@dataclass(frozen=True)
class State:
    """A state: a behaviour module, its parameter (rwm/att/rep or None) and its transitions."""

    behaviour: Behaviour
    param: float | None = None
    transitions: tuple[Transition, ...] = ()

    @property
    def module(self) -> tuple[int, int]:
        """The behaviour module the simulator runs: (behaviour code, parameter as it is used, or -1).

        Attraction and repulsion strengths are truncated to an unsigned 8-bit integer, as AutoMoDe
        stores them, so 4.47 and 4.9 are the same module; exploration's rwm is an integer already.
        """
        b = self.behaviour
        if b is Behaviour.EXPLORATION:
            return int(b), int(self.param)
        if b in (Behaviour.ATTRACTION, Behaviour.REPULSION):
            return int(b), int(np.uint8(int(self.param)))
        return int(b), -1


@dataclass(frozen=True)
class FSM:
    """A probabilistic finite-state machine; state 0 is the initial state.

    `id` is the `--fsm-config <ID>` label of irace/AutoMoDe files; it is kept, not interpreted.
    """

    states: tuple[State, ...]
    id: str | None = None

    @property
    def n_states(self) -> int:
        return len(self.states)

    def __str__(self) -> str:
        return emit_fsm(self)


# ---------------------------------------------------------------------------------------------
# Grammar


_FLAG = re.compile(r"--(nstates|s|rwm|att|rep|n|c|p|w)(\d*)(?:x(\d+))?\Z")


def _number(value: float) -> str:
    """Canonical text of a number: integers without a point, reals in their shortest repr."""
    if float(value).is_integer():
        return str(int(value))
    return repr(float(value))


def emit_fsm(fsm: FSM, *, with_id: bool = True) -> str:
    """The canonical AutoMoDe string of `fsm` (prefixed with `--fsm-config ID` if it has an ID)."""
    parts: list[str] = []
    if with_id and fsm.id is not None:
        parts += ["--fsm-config", fsm.id]
    parts += ["--nstates", str(fsm.n_states)]
    for i, state in enumerate(fsm.states):
        parts += [f"--s{i}", str(int(state.behaviour))]
        if state.behaviour in _BEHAVIOUR_PARAM:
            parts += [f"--{_BEHAVIOUR_PARAM[state.behaviour][0]}{i}", _number(state.param)]
        if fsm.n_states > 1:
            parts += [f"--n{i}", str(len(state.transitions))]
        for j, tr in enumerate(state.transitions):
            coded = tr.target if tr.target < i else tr.target - 1  # skip-own-index
            parts += [f"--n{i}x{j}", str(coded), f"--c{i}x{j}", str(int(tr.condition))]
            parts += [f"--p{i}x{j}", _number(tr.p)]
            if tr.w is not None:
                parts += [f"--w{i}x{j}", _number(tr.w)]
    return " ".join(parts)


def _parse_value(flag: str, text: str, kind: type) -> float:
    try:
        value = float(text)
    except ValueError:
        raise FSMError(f"{flag}: value {text!r} is not a number") from None
    if not math.isfinite(value):
        raise FSMError(f"{flag}: value {text!r} is not a finite number")
    if kind is int and not value.is_integer():
        raise FSMError(f"{flag}: value {text!r} must be an integer")
    return int(value) if kind is int else value


def _check_range(flag: str, what: str, value: float, lo: float, hi: float) -> None:
    if not lo <= value <= hi:
        raise FSMError(f"{flag}: {what} is {_number(value)}, allowed range {_number(lo)}..{_number(hi)}")


def _split_command_line(tokens: list[str]) -> tuple[str | None, list[str]]:
    """The FSM tokens and ID of a string that may carry `--fsm-config [ID]` (and, before it, a command line).

    automode_main takes every token after `--fsm-config` as the FSM; what precedes it (`-c FILE
    --seed 3`) is ARGoS's. A first token that is not a flag is the ID of irace/AutoMoDe files.
    """
    if "--fsm-config" not in tokens:
        return None, tokens
    rest = tokens[tokens.index("--fsm-config") + 1:]
    fsm_id = None
    if rest and not rest[0].startswith("--"):
        fsm_id, rest = rest[0], rest[1:]
    if not rest:
        raise FSMError("--fsm-config: no FSM string after it" if fsm_id is None
                       else f"--fsm-config {fsm_id}: no FSM string after the ID")
    return fsm_id, rest


def _same_value(a: str, b: str) -> bool:
    try:
        return float(a) == float(b)
    except ValueError:
        return a == b


def parse_fsm(text: str, *, strict: bool = False, max_states: int | None = DEFAULT_MAX_STATES) -> FSM:
    """Parse and validate an AutoMoDe `--fsm-config` string.

    Reads what AutoMoDe's FSM builder reads (docs/fsm.md): an optional `--fsm-config [ID]`
    prefix, CRLF and runs of whitespace, flags in any order within their state's and their
    transition's block, a repeated flag with the same value, and (outside strict mode) a state
    without `--n<i>` as a state with no transitions. `strict` enforces the irace domain of
    Vanilla/Chocolate (<= 4 states, xi an integer in 1..10, 1..4 transitions per state);
    otherwise up to `max_states` states (None: any). Raises `FSMError` naming the flag, the
    value and the allowed range.
    """
    tokens = text.split()
    if not tokens:
        raise FSMError("empty FSM string")
    fsm_id, tokens = _split_command_line(tokens)
    flags: dict[str, str] = {}
    position: dict[str, int] = {}  # of the first occurrence, the one AutoMoDe reads
    for k in range(0, len(tokens), 2):
        flag = tokens[k]
        if not _FLAG.match(flag):
            raise FSMError(f"{flag}: unknown flag" if flag.startswith("--")
                           else f"expected a --flag, got {flag!r}")
        if k + 1 == len(tokens):
            raise FSMError(f"{flag}: flag without a value")
        value = tokens[k + 1]
        if value.startswith("--"):
            raise FSMError(f"{flag}: missing value (got flag {value})")
        if flag in flags:
            if not _same_value(flags[flag], value):
                raise FSMError(f"{flag}: given twice with different values ({flags[flag]} and {value}); "
                               "AutoMoDe would read only the first")
            continue
        flags[flag] = value
        position[flag] = k
    used: set[str] = set()

    def take(flag: str, kind: type) -> float:
        if flag not in flags:
            raise FSMError(f"{flag}: missing flag")
        used.add(flag)
        return _parse_value(flag, flags[flag], kind)

    limit = IRACE_MAX_STATES if strict else max_states
    n_states = int(take("--nstates", int))
    _check_range("--nstates", "number of states", n_states, 1, limit if limit is not None else math.inf)
    states = []
    for i in range(n_states):
        code = int(take(f"--s{i}", int))
        _check_range(f"--s{i}", f"behaviour of state {i}", code, 0, len(Behaviour) - 1)
        behaviour = Behaviour(code)
        param = None
        if behaviour in _BEHAVIOUR_PARAM:
            name, lo, hi, kind = _BEHAVIOUR_PARAM[behaviour]
            param = take(f"--{name}{i}", kind)
            _check_range(f"--{name}{i}", f"{behaviour.name.lower()} parameter of state {i}", param, lo, hi)
        for name, *_ in _BEHAVIOUR_PARAM.values():
            if f"--{name}{i}" in flags and f"--{name}{i}" not in used:
                raise FSMError(f"--{name}{i}: parameter given for state {i}, whose behaviour "
                               f"{code} ({behaviour.name.lower()}) has no {name} parameter")
        transitions = []
        # AutoMoDe reads a state without --n<i> as one with no transitions; irace always writes it.
        if (n_states > 1) if strict else f"--n{i}" in flags:
            n_out = int(take(f"--n{i}", int))
            _check_range(f"--n{i}", f"number of transitions of state {i}", n_out, 1 if strict else 0,
                         MAX_TRANSITIONS if n_states > 1 else 0)
            for j in range(n_out):
                transitions.append(_parse_transition(take, flags, used, i, j, n_states, strict))
        states.append(State(behaviour, param, tuple(transitions)))
    for flag in flags:
        if flag not in used:
            raise FSMError(f"{flag}: unexpected flag for an FSM with {n_states} state(s) "
                           "and these transition counts")
    _check_blocks(position, states)
    return FSM(tuple(states), fsm_id)


def _check_blocks(position: dict[str, int], states: list[State]) -> None:
    """Each flag must lie where AutoMoDe's builder looks for it, or ARGoS would run another FSM.

    The builder reads state i from the first `--s<i>` to the first `--s<i+1>` (or the end), and
    transition j of it from `--n<i>x<j>` to `--n<i>x<j+1>` (or the state's end); it never reads a
    flag that lies elsewhere.
    """
    n = len(states)
    for i in range(1, n):
        if position[f"--s{i}"] < position[f"--s{i - 1}"]:
            raise FSMError(f"--s{i}: comes before --s{i - 1}; AutoMoDe reads the states in order")
    for i, state in enumerate(states):
        start, stop = position[f"--s{i}"], position[f"--s{i + 1}"] if i + 1 < n else math.inf
        where = f"--s{i} to " + (f"--s{i + 1}" if i + 1 < n else "the end")
        own = [f"--n{i}"] + [f"--{name}{i}" for name, *_ in _BEHAVIOUR_PARAM.values()]
        heads = [f"--n{i}x{j}" for j in range(len(state.transitions))]
        for flag in own + heads:
            if flag in position and not start < position[flag] < stop:
                raise FSMError(f"{flag}: outside the flags of state {i}, which AutoMoDe reads from {where}")
        for j, head in enumerate(heads):
            t_stop = position[heads[j + 1]] if j + 1 < len(heads) else stop
            if position[head] > t_stop:
                raise FSMError(f"{heads[j + 1]}: comes before {head}; AutoMoDe reads the transitions in order")
            t_where = f"{head} to " + (heads[j + 1] if j + 1 < len(heads) else f"the end of state {i}")
            for flag in (f"--c{i}x{j}", f"--p{i}x{j}", f"--w{i}x{j}"):
                if flag in position and not position[head] < position[flag] < t_stop:
                    raise FSMError(f"{flag}: outside the flags of transition {j} of state {i}, which AutoMoDe "
                                   f"reads from {t_where}")


def _parse_transition(take, flags, used, i: int, j: int, n_states: int, strict: bool) -> Transition:
    where = f"transition {j} of state {i}"  # e.g. "--p0x1: beta of transition 1 of state 0 is 2, ..."
    coded = int(take(f"--n{i}x{j}", int))
    _check_range(f"--n{i}x{j}", f"target of {where}", coded, 0, n_states - 2)
    target = coded if coded < i else coded + 1
    code = int(take(f"--c{i}x{j}", int))
    _check_range(f"--c{i}x{j}", f"condition type of {where}", code, 0, len(Condition) - 1)
    condition = Condition(code)
    w = None
    if condition in _NEIGHBOUR_CONDITIONS:
        p = take(f"--p{i}x{j}", int if strict else float)
        _check_range(f"--p{i}x{j}", f"xi of {where}", p, *(IRACE_XI_RANGE if strict else XI_RANGE))
        w = take(f"--w{i}x{j}", float)
        _check_range(f"--w{i}x{j}", f"eta of {where}", w, *ETA_RANGE)
    else:
        p = take(f"--p{i}x{j}", float)
        _check_range(f"--p{i}x{j}", f"beta of {where}", p, *BETA_RANGE)
        if f"--w{i}x{j}" in flags:
            raise FSMError(f"--w{i}x{j}: eta given for {where}, whose condition {code} "
                           f"({condition.name.lower()}) has no eta")
    return Transition(target, condition, float(p), None if w is None else float(w))


# ---------------------------------------------------------------------------------------------
# Variants: a target FSM and how the behaviour FSM's states map onto it


def state_index_map(state_map: Sequence[int | None]) -> npt.NDArray[np.int64]:
    """A state map as an index array: the target state of each behaviour state, -1 where it was removed."""
    return np.array([-1 if t is None else int(t) for t in state_map], dtype=np.int64)


@dataclass(frozen=True)
class Variant:
    """A target FSM with the map from the behaviour FSM's states to its states.

    `state_map[s]` is the target state that behaviour state s became, or None if it was
    removed. Estimators need it whenever the state count changes (state removal, addition).
    """

    fsm: FSM
    state_map: tuple[int | None, ...]
    label: str = ""

    @classmethod
    def same_states(cls, fsm: FSM, label: str = "") -> Variant:
        """A variant whose states are the behaviour's, one for one (parameter changes)."""
        return cls(fsm, tuple(range(fsm.n_states)), label)


def remove_state(fsm: FSM, k: int) -> Variant:
    """Remove state k: drop the transitions into it and re-index the states after it.

    If k is the initial state, the next state becomes the initial one (the states keep their
    order). States may become unreachable or lose all their transitions; the search's own
    removal operator filters those cases, the thesis's removal protocol keeps them.
    """
    if fsm.n_states < 2 or not 0 <= k < fsm.n_states:
        raise FSMError(f"cannot remove state {k} of an FSM with {fsm.n_states} state(s)")
    mapping = tuple(None if s == k else (s if s < k else s - 1) for s in range(fsm.n_states))
    states = []
    for s, state in enumerate(fsm.states):
        if s == k:
            continue
        kept = tuple(Transition(mapping[tr.target], tr.condition, tr.p, tr.w)
                     for tr in state.transitions if tr.target != k)
        states.append(State(state.behaviour, state.param, kept))
    return Variant(FSM(tuple(states), fsm.id), mapping, f"remove state {k}")


# ---------------------------------------------------------------------------------------------
# Condition probabilities and the exact step likelihood


def condition_probability(
    condition: Condition | int, p: float, w: float | None,
    neighbours: npt.ArrayLike, ground: npt.ArrayLike,
) -> npt.NDArray[np.float64]:
    """Probability that a condition fires, broadcast over arrays of neighbour counts and ground classes.

    As AutoMoDe: xi is truncated to an integer; the sigmoid 1/(1+exp(eta(xi-n))) is evaluated
    with `expit`, which cannot overflow.
    """
    n = np.asarray(neighbours, dtype=np.float64)
    g = np.asarray(ground)
    condition = Condition(condition)
    if condition in (Condition.BLACK_FLOOR, Condition.GRAY_FLOOR, Condition.WHITE_FLOOR):
        prob = np.where(g == int(condition), p, 0.0)
    elif condition is Condition.FIXED_PROBABILITY:
        prob = np.full(np.broadcast_shapes(n.shape, g.shape), p, dtype=np.float64)
    else:
        sigmoid = expit(float(w) * (n - math.trunc(p)))  # = 1 / (1 + exp(eta (xi - n)))
        prob = sigmoid if condition is Condition.NEIGHBOURS_COUNT else expit(-float(w) * (n - math.trunc(p)))
    return np.broadcast_to(prob, np.broadcast_shapes(n.shape, g.shape)).astype(np.float64)


def condition_table(fsm: FSM, max_neighbours: int) -> npt.NDArray[np.float64]:
    """`C[state, n, ground, j]`: probability that transition j of `state` fires, n in 0..max_neighbours.

    Missing transitions (j >= number of transitions) have probability 0. This one table feeds
    both the simulator's sampler and the likelihood, so they cannot disagree.
    """
    n = np.arange(max_neighbours + 1)[:, None]
    g = np.arange(3)[None, :]
    table = np.zeros((fsm.n_states, max_neighbours + 1, 3, MAX_TRANSITIONS))
    for i, state in enumerate(fsm.states):
        for j, tr in enumerate(state.transitions):
            table[i, :, :, j] = condition_probability(tr.condition, tr.p, tr.w, n, g)
    return table


def target_table(fsm: FSM) -> npt.NDArray[np.int64]:
    """`T[state, j]`: real target of transition j of `state` (-1 where there is no transition j)."""
    targets = np.full((fsm.n_states, MAX_TRANSITIONS), -1, dtype=np.int64)
    for i, state in enumerate(fsm.states):
        for j, tr in enumerate(state.transitions):
            targets[i, j] = tr.target
    return targets


def first_fire_probabilities(probs: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """P(condition k is the one that fires) under AutoMoDe's random-order rule, over the last axis.

    With uniform random order, P_k = p_k * integral_0^1 prod_{j != k} (1 - t p_j) dt, which
    equals the subset sum of automode-semantics.md 1.3 (expand the product in t and 1 - t).
    The integral of the polynomial is exact: sum_r c_r / (r + 1).
    """
    m = probs.shape[-1]
    out = np.empty_like(probs)
    for k in range(m):
        others = np.delete(probs, k, axis=-1)
        coeffs = np.zeros(probs.shape[:-1] + (m,))  # polynomial in t, degree <= m - 1
        coeffs[..., 0] = 1.0
        for j in range(m - 1):
            shifted = np.zeros_like(coeffs)
            shifted[..., 1:] = coeffs[..., :-1]
            coeffs = coeffs - others[..., j : j + 1] * shifted
        out[..., k] = probs[..., k] * (coeffs / np.arange(1, m + 1)).sum(axis=-1)
    return out


def transition_likelihood(
    fsm: FSM, max_neighbours: int, *, model: Literal["automode", "seed"] = "automode",
) -> npt.NDArray[np.float64]:
    """`P[state, n, ground, next_state]` for one checked (non-entry) step.

    model="automode": the exact marginal of the stepping rule, stay probability included;
    rows sum to 1. model="seed": the seed code's approximation, P(stay) = 1/k and
    P(s -> s') = (sum of the probabilities of the conditions leading to s') / k with k the
    number of outgoing transitions (not a distribution; kept to reproduce its numbers).
    """
    cond = condition_table(fsm, max_neighbours)
    targets = target_table(fsm)
    S = fsm.n_states
    table = np.zeros((S, max_neighbours + 1, 3, S))
    for i, state in enumerate(fsm.states):
        k = len(state.transitions)
        if k == 0:
            table[i, :, :, i] = 1.0
            continue
        p = cond[i, :, :, :k]
        if model == "automode":
            fire = first_fire_probabilities(p)
            table[i, :, :, i] = np.prod(1.0 - p, axis=-1)
        elif model == "seed":
            fire = p / k
            table[i, :, :, i] = 1.0 / k
        else:
            raise ValueError(f"unknown likelihood model {model!r}")
        for j in range(k):
            table[i, :, :, targets[i, j]] += fire[..., j]
    return table


def sample_transitions(
    cond: npt.NDArray[np.float64], targets: npt.NDArray[np.int64],
    state: npt.NDArray[np.integer], neighbours: npt.NDArray[np.integer], ground: npt.NDArray[np.integer],
    rng: np.random.Generator,
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """One checked step of AutoMoDe's stepping rule for many robots at once.

    `cond` and `targets` come from `condition_table` and `target_table`. Each robot's
    conditions are tested in a fresh uniformly random order, first success wins: drawing a
    random priority key per condition and taking the successful one with the smallest key is
    the same thing. Returns (fired transition index or -1, next state).
    """
    p = cond[state, neighbours, ground]  # (robots, MAX_TRANSITIONS); 0 where no transition
    success = rng.random(p.shape) < p
    keys = np.where(success, rng.random(p.shape), 2.0)
    first = np.argmin(keys, axis=1)
    fired = np.where(success.any(axis=1), first, -1)
    nxt = np.where(fired >= 0, targets[state, np.maximum(fired, 0)], state)
    return fired, nxt
