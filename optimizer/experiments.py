"""The thesis's experiment protocols: how well do estimators predict, and how well do they rank?

`prediction`: simulate a base FSM (R runs), build targets of one kind (parameter variants of the
two most active transitions, single-state removals, random operator mutations), measure every
target with the same seeds (common random numbers), predict every target with each estimator
from the base's traces, and score the predictions (NSE, Pearson, Spearman, p_k, top-3 hit).
`local-search` is the same protocol on a neighbourhood drawn as the search draws it.
`benchmarks/prediction_quality.py` runs the prediction protocol over missions, bases and kinds.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field

import numpy as np

from optimizer.mutations import (
    MIXES,
    MutationContext,
    is_valid_design,
    neighbourhood,
    transition_activity,
    vary_params,
)
from sim.errors import PfsmError
from sim.fsm import FSM, Variant, emit_fsm, remove_state
from sim.trace import TraceSet

TARGET_KINDS = ("params-mild", "params-drastic", "removal", "random", "neighbourhood", "behaviour", "transition")
_SIGMA = {"params-mild": 0.1, "params-drastic": 0.4}
#: the mutations that change what a state does, not when it leaves: invisible to importance sampling
BEHAVIOUR_MIX = {"change_behaviour": 1.0, "change_behaviour_param": 1.0, "add_state": 1.0}
#: the mutations that change a transition's existence, ends or condition (not the thesis's variation)
TRANSITION_MIX = {"add_transition": 1.0, "remove_transition": 1.0, "change_transition_end": 1.0,
                  "change_condition": 1.0, "change_condition_param": 1.0}
_MIX_OF_KIND = {"behaviour": BEHAVIOUR_MIX, "transition": TRANSITION_MIX, "random": MIXES["kuckling"],
                "neighbourhood": MIXES["all"]}

EstimatorSpec = str | tuple[str, str, dict]  # a name, or (label, name, options) for a variant


def make_targets(base: FSM, traces: TraceSet, kind: str, count: int, rng: np.random.Generator,
                 max_states: int = 4) -> list[Variant]:
    """Targets of one kind: distinct, never the base itself.

    params-mild / params-drastic: the thesis's variation of the two most active transitions with
    a perturbation of std 0.1 / 0.4 on probabilities (xi moves by 1-2, eta by 20 x std);
    removal: every single-state removal (the thesis keeps them even when states become
    unreachable); random: mutations by the Kuckling et al. operators; neighbourhood: what the
    search draws (every operator, the thesis's variation included); behaviour: the operators that
    change a state's behaviour module or parameter, or add a state (`BEHAVIOUR_MIX`); transition:
    the operators that add, remove, re-route or re-condition a transition (`TRANSITION_MIX`).
    A base outside the design space (elite 615 has an unreachable state) gets mutants that need not
    be valid designs either; a valid base gets valid ones only.
    """
    if kind == "removal":
        return [remove_state(base, k) for k in range(base.n_states)] if base.n_states > 1 else []
    limit = max(max_states, base.n_states)
    valid = is_valid_design(base, limit)  # if not (e.g. an unreachable state), its mutants need not be valid
    if kind in _MIX_OF_KIND:  # neighbourhood: as the search draws it (every operator)
        ctx = MutationContext(max_states=limit, activity=transition_activity(traces), valid_only=valid)
        return neighbourhood(base, rng, count, mix=_MIX_OF_KIND[kind], context=ctx)
    if kind not in _SIGMA:
        raise PfsmError(f"unknown target kind {kind!r}; known: {', '.join(TARGET_KINDS)}")
    ctx = MutationContext(max_states=limit, activity=transition_activity(traces), sigma=_SIGMA[kind],
                          valid_only=valid)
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
    top3_hit: bool  # does the top 3 by prediction contain a best measured target (any, when J ties)?
    p_k: list[float]  # k = 1..4
    seconds_per_target: float
    mean_ess: float | None = None
    ess: list[float | None] = field(default_factory=list)  # per target
    intervals: list[tuple[float, float] | None] = field(default_factory=list)  # per target (when ci=True)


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
    measured_se: list[float] = field(default_factory=list)  # standard error of each measured mean (std / sqrt(R))


def score_predictions(measured: Sequence[float], base_mean: float, name: str, predictions: Sequence[float],
                      seconds: float, ess: Sequence[float | None] = (),
                      intervals: Sequence[tuple[float, float] | None] = ()) -> EstimatorScore:
    """NSE, correlations, top-3 hit and p_k of one estimator's predictions."""
    from estimators import nse, p_k, pearson, spearman

    J, P = np.asarray(measured, float), np.asarray(predictions, float)
    n = len(J)
    corr = (pearson(J, P), spearman(J, P)) if n >= 2 else (math.nan, math.nan)
    top3 = np.argsort(-P, kind="stable")[:3]
    pk = [p_k(base_mean, J, P, k) for k in range(1, min(4, n) + 1)] if base_mean > 0 and n else []
    valid_ess = [e for e in ess if e is not None]
    return EstimatorScore(name, [float(p) for p in P], float(np.mean(nse(J, P))) if n else math.nan, *corr,
                          bool(n and np.any(J[top3] == J.max())), pk, seconds,
                          float(np.mean(valid_ess)) if valid_ess else None,
                          [None if e is None else float(e) for e in ess],
                          [None if i is None else (float(i[0]), float(i[1])) for i in intervals])


def prediction_experiment(
    base: FSM, mission: str, *, kind: str = "params-mild", count: int = 20,
    estimators: Sequence[EstimatorSpec] = ("dwis",), options: dict[str, dict] | None = None, runs: int = 30,
    seed: int = 0, steps: int | None = None, robots: int = 20, executor: Executor | None = None,
    targets: Sequence[Variant] | None = None, base_traces: TraceSet | None = None,
    target_scores: Sequence[Sequence[float]] | None = None,
) -> PredictionResult:
    """Run the prediction protocol for one base FSM and one kind of targets.

    `estimators` holds names (with `options[name]`) or (label, name, options) variants; each is timed
    on a fresh `Neighbourhood` (its per-behaviour work included). `base_traces`, if given, must be
    the base's runs on the protocol's seeds (so several kinds can share one simulation of the base);
    `target_scores`, if given (with `targets`), the targets' scores on those seeds (e.g. from a cache).
    """
    from estimators import Neighbourhood, p_k_perfect, p_k_random
    from sim import derive_seeds, run_many

    seeds = derive_seeds(seed, runs)
    if base_traces is None:
        base_traces = run_many(base, mission, seeds, steps=steps, robots=robots, executor=executor)
    if targets is None:
        targets = make_targets(base, base_traces, kind, count, np.random.default_rng([seed, 1]))
    if not targets:
        raise PfsmError(f"no targets of kind {kind!r} for this base FSM")
    if target_scores is None:
        target_scores = [run_many(t.fsm, mission, seeds, steps=steps, robots=robots, executor=executor).scores
                         for t in targets]
    elif len(target_scores) != len(targets):
        raise PfsmError(f"{len(target_scores)} score lists for {len(targets)} targets")
    measured = [float(np.mean(x)) for x in target_scores]
    measured_se = [float(np.std(x, ddof=1) / math.sqrt(len(x))) if len(x) > 1 else math.nan for x in target_scores]
    scores = []
    for spec in estimators:
        label, name, opts = (spec, spec, (options or {}).get(spec, {})) if isinstance(spec, str) else spec
        started = time.perf_counter()
        preds = Neighbourhood(base, list(targets), base_traces).estimate(name, **opts)
        seconds = (time.perf_counter() - started) / len(targets)
        scores.append(score_predictions(measured, base_traces.mean_score, label, [p.value for p in preds], seconds,
                                        [p.ess for p in preds], [p.interval for p in preds]))
    J, j0 = np.asarray(measured), base_traces.mean_score
    ks = range(1, min(4, len(J)) + 1)
    return PredictionResult(
        mission, emit_fsm(base, with_id=False), j0, kind, [emit_fsm(t.fsm, with_id=False) for t in targets],
        [t.label for t in targets], measured, scores,
        [p_k_random(j0, J, k) for k in ks] if j0 > 0 else [], [p_k_perfect(j0, J, k) for k in ks] if j0 > 0 else [],
        measured_se)
