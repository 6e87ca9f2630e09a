"""The thesis's experiment protocols: how well do estimators predict, and how well do they rank?

`prediction`: simulate a base FSM (R runs), build targets of one kind (parameter variants of the
two most active transitions, single-state removals, random operator mutations), measure every
target with the same seeds (common random numbers), predict every target with each estimator
from the base's traces, and score the predictions (NSE, Pearson, Spearman, p_k, top-3 hit).
`local-search` is the same protocol on a neighbourhood drawn as the search draws it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field

import numpy as np

from optimizer.mutations import MIXES, MutationContext, neighbourhood, transition_activity, vary_params
from sim.errors import PfsmError
from sim.fsm import FSM, Variant, emit_fsm, remove_state
from sim.trace import TraceSet

TARGET_KINDS = ("params-mild", "params-drastic", "removal", "random", "neighbourhood")
_SIGMA = {"params-mild": 0.1, "params-drastic": 0.4}


def make_targets(base: FSM, traces: TraceSet, kind: str, count: int, rng: np.random.Generator,
                 max_states: int = 4) -> list[Variant]:
    """Targets of one kind: distinct, never the base itself.

    params-mild / params-drastic: the thesis's variation of the two most active transitions with
    a perturbation of std 0.1 / 0.4 on probabilities (xi moves by 1-2, eta by 20 x std);
    removal: every single-state removal (the thesis keeps them even when states become
    unreachable); random: mutations by the Kuckling et al. operators; neighbourhood: what the
    search draws (every operator, the thesis's variation included).
    """
    if kind == "removal":
        return [remove_state(base, k) for k in range(base.n_states)] if base.n_states > 1 else []
    if kind in ("random", "neighbourhood"):  # neighbourhood: as the search draws it (every operator)
        mix = MIXES["kuckling" if kind == "random" else "all"]
        ctx = MutationContext(max_states=max(max_states, base.n_states), activity=transition_activity(traces))
        return neighbourhood(base, rng, count, mix=mix, context=ctx)
    if kind not in _SIGMA:
        raise PfsmError(f"unknown target kind {kind!r}; known: {', '.join(TARGET_KINDS)}")
    ctx = MutationContext(max_states=max(max_states, base.n_states), activity=transition_activity(traces),
                          sigma=_SIGMA[kind])
    seen, out = {emit_fsm(base, with_id=False)}, []
    for _ in range(50 * count):
        if len(out) == count:
            break
        variant = vary_params(base, rng, ctx)
        if variant is not None and emit_fsm(variant.fsm, with_id=False) not in seen:
            seen.add(emit_fsm(variant.fsm, with_id=False))
            out.append(Variant(variant.fsm, variant.state_map, f"{kind}: {variant.label}"))
    return out


@dataclass(frozen=True)
class EstimatorScore:
    """How one estimator did on one set of targets."""

    estimator: str
    predictions: list[float]
    nse: float  # mean normalised squared error over targets
    pearson: float
    spearman: float
    top3_hit: bool  # does the top 3 by prediction contain the best measured target?
    p_k: list[float]  # k = 1..4
    seconds_per_target: float
    mean_ess: float | None = None


@dataclass(frozen=True)
class PredictionResult:
    mission: str
    base: str
    base_mean: float
    kind: str
    targets: list[str]
    labels: list[str]
    measured: list[float]
    scores: list[EstimatorScore] = field(default_factory=list)
    p_k_random: list[float] = field(default_factory=list)
    p_k_perfect: list[float] = field(default_factory=list)


def score_predictions(measured: Sequence[float], base_mean: float, name: str, predictions: Sequence[float],
                      seconds: float, ess: Sequence[float | None] = ()) -> EstimatorScore:
    """NSE, correlations, top-3 hit and p_k of one estimator's predictions."""
    from estimators import nse, p_k, pearson, spearman

    J, P = np.asarray(measured, float), np.asarray(predictions, float)
    n = len(J)
    corr = (pearson(J, P), spearman(J, P)) if n >= 2 else (math.nan, math.nan)
    top3 = np.argsort(-P, kind="stable")[:3]
    pk = [p_k(base_mean, J, P, k) for k in range(1, min(4, n) + 1)] if base_mean > 0 and n else []
    valid_ess = [e for e in ess if e is not None]
    return EstimatorScore(name, [float(p) for p in P], float(np.mean(nse(J, P))) if n else math.nan, *corr,
                          bool(n and int(np.argmax(J)) in top3), pk, seconds,
                          float(np.mean(valid_ess)) if valid_ess else None)


def prediction_experiment(
    base: FSM, mission: str, *, kind: str = "params-mild", count: int = 20, estimators: Sequence[str] = ("dwis",),
    options: dict[str, dict] | None = None, runs: int = 30, seed: int = 0, steps: int = 2500, robots: int = 20,
    executor: Executor | None = None, targets: Sequence[Variant] | None = None,
) -> PredictionResult:
    """Run the prediction protocol for one base FSM and one kind of targets."""
    from estimators import Neighbourhood, p_k_perfect, p_k_random
    from sim import derive_seeds, run_many

    seeds = derive_seeds(seed, runs)
    base_traces = run_many(base, mission, seeds, steps=steps, robots=robots, executor=executor)
    if targets is None:
        targets = make_targets(base, base_traces, kind, count, np.random.default_rng([seed, 1]))
    if not targets:
        raise PfsmError(f"no targets of kind {kind!r} for this base FSM")
    measured = [run_many(t.fsm, mission, seeds, steps=steps, robots=robots, executor=executor).mean_score
                for t in targets]
    hood = Neighbourhood(base, list(targets), base_traces)
    scores = []
    for name in estimators:
        started = time.perf_counter()
        preds = hood.estimate(name, **(options or {}).get(name, {}))
        seconds = (time.perf_counter() - started) / len(targets)
        scores.append(score_predictions(measured, base_traces.mean_score, name, [p.value for p in preds], seconds,
                                        [p.ess for p in preds]))
    J, j0 = np.asarray(measured), base_traces.mean_score
    ks = range(1, min(4, len(J)) + 1)
    return PredictionResult(
        mission, emit_fsm(base, with_id=False), j0, kind, [emit_fsm(t.fsm, with_id=False) for t in targets],
        [t.label for t in targets], measured, scores,
        [p_k_random(j0, J, k) for k in ks] if j0 > 0 else [], [p_k_perfect(j0, J, k) for k in ks] if j0 > 0 else [])
