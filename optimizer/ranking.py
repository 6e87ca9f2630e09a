"""How a neighbourhood's candidates are ordered for the top-k slots: the share of each pool, rankings taken in turns,
and the orders of the pool the estimator cannot see."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

import numpy as np

from optimizer.config import RANK_BY


def slot_counts(n_seen: int, n_blind: int, k: int, share: int) -> tuple[int, int]:
    """How many of the k slots go to the ranked visible candidates and to the invisible pool (of n_seen and
    n_blind candidates): the pool gets up to `share`, the estimator keeps at least one slot whenever it sees a
    candidate (it is the point of the loop), and a pool with too few candidates leaves its slots to the other."""
    blind = min(share, n_blind, k - 1 if n_seen else k)
    seen = min(k - blind, n_seen)
    return seen, min(k - seen, n_blind)


def ranked_in_turns(candidates: list[int], info: list[dict], keys: list[str],
                    table: dict[str, Callable[[dict], float]] = RANK_BY) -> list[int]:
    """`candidates` (indices into `info`) in the order the ranked slots take them: each of `keys` (in `table`) in
    turn takes its best not yet taken (ties: the point delta, then the index). One key: a plain ranking."""
    orders = [sorted(candidates, key=lambda i, f=table[k]: (-f(info[i]), -info[i]["delta"], i)) for k in keys]
    out: list[int] = []
    taken: set[int] = set()
    while len(out) < len(candidates):
        for order in orders:
            best = next((i for i in order if i not in taken), None)
            if best is not None:
                out.append(best)
                taken.add(best)
    return out


def per_operator_order(candidates: list[int], operators: list[str], rng: np.random.Generator) -> list[int]:
    """`candidates` in turns over their operators: in a random order of the operators, each takes a random one of
    its candidates per turn, until every candidate is placed."""
    groups: dict[str, list[int]] = {}
    for i, op in zip(candidates, operators, strict=True):
        groups.setdefault(op, []).append(i)
    queues = [[g[j] for j in rng.permutation(len(g))] for g in groups.values()]
    queues = [queues[j] for j in rng.permutation(len(queues))]
    out: list[int] = []
    for turn in range(max(map(len, queues), default=0)):
        out.extend(q[turn] for q in queues if turn < len(q))
    return out


def history_order(candidates: list[int], operators: list[str], mean_gain: Mapping[str, float],
                  rng: np.random.Generator) -> list[int]:
    """`candidates` best first by their operator's mean relative gain on the first race stage so far in this
    search (`mean_gain`: operator -> that mean, for the operators raced); operators not raced yet first of all
    (nothing is known: try them), and equals in a random order."""
    def key(j: int) -> float:
        return -mean_gain.get(operators[j], math.inf)

    return [candidates[j] for j in sorted(rng.permutation(len(candidates)).tolist(), key=key)]
