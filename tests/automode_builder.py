"""A literal port of how ARGoS3-AutoMoDe's `AutoMoDeFsmBuilder` reads an FSM string (for tests).

The builder tokenises on whitespace, finds the first `--nstates`, reads state i from the first
`--s<i>` up to the first `--s<i+1>` and transition j from the first `--n<i>x<j>` up to the first
`--n<i>x<j+1>`, taking the token after each flag it looks for (atoi / strtod) and ignoring every
other token. Where the C++ would dereference past a missing flag (undefined behaviour), this
port raises `Unreadable`; an out-of-range target (`std::vector::at`) raises it too.
"""

from __future__ import annotations

import re

from sim.fsm import FSM, Behaviour, Condition, State, Transition


class Unreadable(Exception):
    """AutoMoDe would fail or behave undefined on this string."""


def _after(tokens: list[str], flag: str) -> str:
    if flag not in tokens:
        raise Unreadable(flag)
    k = tokens.index(flag)
    if k + 1 >= len(tokens):
        raise Unreadable(flag)
    return tokens[k + 1]


def _atoi(text: str) -> int:
    match = re.match(r"\s*[+-]?\d+", text)
    return int(match.group()) if match else 0


def _strtod(text: str) -> float:
    match = re.match(r"\s*[+-]?(\d+\.?\d*([eE][+-]?\d+)?|\.\d+([eE][+-]?\d+)?)", text)
    return float(match.group()) if match else 0.0


def read_like_automode(text: str) -> FSM:
    tokens = text.split()
    if "--fsm-config" in tokens:  # automode_main passes what follows it to the builder
        tokens = tokens[tokens.index("--fsm-config") + 1:]
    n = _atoi(_after(tokens, "--nstates"))
    states = []
    for i in range(n):
        if f"--s{i}" not in tokens or (i + 1 < n and f"--s{i + 1}" not in tokens):
            raise Unreadable(f"--s{i}")
        first = tokens.index(f"--s{i}")
        second = tokens.index(f"--s{i + 1}") if i + 1 < n else len(tokens)
        if second < first:
            raise Unreadable(f"--s{i + 1} before --s{i}")
        block = tokens[first:second]
        behaviour = Behaviour(_atoi(_after(block, f"--s{i}")))
        param = None
        name = {Behaviour.EXPLORATION: "rwm", Behaviour.ATTRACTION: "att", Behaviour.REPULSION: "rep"}.get(behaviour)
        if name is not None:
            param = _strtod(_after(block, f"--{name}{i}"))
        transitions = []
        if f"--n{i}" in block:
            m = _atoi(_after(block, f"--n{i}"))
            for j in range(m):
                head = f"--n{i}x{j}"
                if head not in block or (j + 1 < m and f"--n{i}x{j + 1}" not in block):
                    raise Unreadable(head)
                t_first = block.index(head)
                t_second = block.index(f"--n{i}x{j + 1}") if j + 1 < m else len(block)
                if t_second < t_first:
                    raise Unreadable(f"--n{i}x{j + 1} before {head}")
                sub = block[t_first:t_second]
                destinations = [s for s in range(n) if s != i]
                coded = _atoi(_after(sub, head))
                if not 0 <= coded < len(destinations):
                    raise Unreadable(f"{head} out of range")
                condition = Condition(_atoi(_after(sub, f"--c{i}x{j}")))
                p = _strtod(_after(sub, f"--p{i}x{j}"))
                w = None
                if condition in (Condition.NEIGHBOURS_COUNT, Condition.INVERTED_NEIGHBOURS_COUNT):
                    w = _strtod(_after(sub, f"--w{i}x{j}"))
                transitions.append(Transition(destinations[coded], condition, p, w))
        states.append(State(behaviour, param, tuple(transitions)))
    return FSM(tuple(states))
