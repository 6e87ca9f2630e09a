"""Off-policy estimators: predict a target FSM's mean score from a behaviour FSM's traces.

    from estimators import estimate
    predictions = estimate("dwis", behaviour, targets, traces, gamma=0.99, ci=True)

`list_estimators()` describes every registered name and its options; `Neighbourhood` scores one
neighbourhood with several estimators while computing the per-behaviour quantities once.
Specification: docs/estimators.md.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from estimators import marginal as _marginal  # noqa: F401  (registers the estimators)
from estimators import model_based as _model_based  # noqa: F401
from estimators import per_decision as _per_decision  # noqa: F401
from estimators._core import (
    EstimatorError,
    Improvement,
    Neighbourhood,
    Prediction,
    RunStats,
    check_options,
    estimate_improvement,
    list_estimators,
    register_estimator,
)
from estimators.metrics import (
    conformal_stretch,
    denoised_means,
    group_bootstrap_interval,
    interval_coverage,
    leave_one_group_out_coverage,
    mean_within_spearman,
    needed_stretch,
    noise_ceiling_spearman,
    nse,
    p_k,
    p_k_noise_ceiling,
    p_k_perfect,
    p_k_random,
    pearson,
    spearman,
    within_spearman,
)
from sim.fsm import FSM, Variant
from sim.trace import TraceSet


def estimate(name: str, behaviour: FSM | None, targets: Sequence[FSM | Variant], traces: TraceSet,
             **options: Any) -> list[Prediction]:
    """Predict the mean score of every target from `traces` of `behaviour` with estimator `name`.

    A plain FSM target must have the behaviour's states (identity state map); state removal and
    other changes of the state count need a `sim.fsm.Variant`. `behaviour=None` uses the traces' FSM.
    Options: see `list_estimators()`; a bad name or option raises `EstimatorError`.
    """
    return Neighbourhood(behaviour, targets, traces).estimate(name, **options)


def improvement(name: str, behaviour: FSM, targets: Sequence[FSM | Variant], traces: TraceSet,
                **options: Any) -> list[Improvement]:
    """Each target's predicted gain over `behaviour` itself, paired bootstrap included (see `Improvement`)."""
    return estimate_improvement(Neighbourhood(behaviour, [*targets, behaviour], traces), name, options)


def rank(name: str, behaviour: FSM | None, targets: Sequence[FSM | Variant], traces: TraceSet,
         **options: Any) -> list[int]:
    """Indices of `targets`, best predicted first (ties keep the targets' order)."""
    values = [p.value for p in estimate(name, behaviour, targets, traces, **options)]
    return sorted(range(len(values)), key=lambda k: -values[k])


__all__ = ["estimate", "improvement", "Improvement", "rank", "list_estimators", "check_options", "register_estimator",
           "Neighbourhood", "Prediction", "RunStats", "EstimatorError", "nse", "pearson", "spearman", "p_k",
           "p_k_random", "p_k_perfect", "mean_within_spearman", "within_spearman", "group_bootstrap_interval",
           "interval_coverage", "needed_stretch",
           "conformal_stretch", "leave_one_group_out_coverage", "denoised_means",
           "noise_ceiling_spearman", "p_k_noise_ceiling"]
