"""Running many simulations: picklable jobs and an executor seam (serial, process pool, or Dask's).

A job is plain data (FSM text, mission key, seed, steps, robots): never a pymunk space. Results
come back in the order of the seeds, and a run depends only on its job, so serial and parallel
execution give identical TraceSets.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from typing import TypeVar

import numpy as np

from sim.engine import DEFAULT_ROBOTS, DEFAULT_STEPS, canonical_fsm, simulate
from sim.errors import MissionError
from sim.fsm import FSM
from sim.missions import Mission, get_mission, mission_key
from sim.trace import Trace, TraceSet

_T = TypeVar("_T")


@dataclass(frozen=True)
class SimJob:
    """One run to do: everything a worker process needs, as plain picklable values."""

    fsm: str
    mission: str
    seed: int
    steps: int = DEFAULT_STEPS
    robots: int = DEFAULT_ROBOTS


def run_job(job: SimJob) -> Trace:
    """Run one job and return its trace (top-level, so executors can pickle it)."""
    return simulate(job.fsm, job.mission, job.seed, steps=job.steps, robots=job.robots).trace


def derive_seeds(master: int, runs: int) -> list[int]:
    """Per-run seeds from a master seed: `SeedSequence(master).spawn(runs)`, one 63-bit integer each."""
    if runs < 0:
        raise MissionError(f"runs is {runs}, must be at least 0")
    return [int(child.generate_state(2, dtype=np.uint64)[0] >> np.uint64(1))
            for child in np.random.SeedSequence(master).spawn(runs)]


def score_job(job: SimJob) -> float:
    """Run one job and return only its score (what a batch evaluation keeps)."""
    return float(simulate(job.fsm, job.mission, job.seed, steps=job.steps, robots=job.robots).score)


def run_many(fsm: FSM | str, mission: str | Mission, seeds: Sequence[int], *, steps: int | None = None,
             robots: int = DEFAULT_ROBOTS, executor: Executor | None = None, workers: int = 1,
             progress: Callable[[int], None] | None = None) -> TraceSet:
    """Run `fsm` in `mission` once per seed and stack the traces (ordered as `seeds`).

    Serial when `workers == 1` and no executor is given; otherwise on `executor` (e.g. a Dask
    client's `get_executor()`) or a ProcessPoolExecutor with `workers` processes. `progress`, if
    given, is called with the number of runs finished so far after each run.
    """
    text = canonical_fsm(fsm)
    name = mission_key(mission)
    steps = get_mission(mission).default_steps if steps is None else steps
    jobs = _jobs([text], name, seeds, steps, robots, workers)
    traces = _execute(run_job, jobs, executor, workers, progress)
    meta = {"steps": steps, "robots": robots, "simulator": "pfsm-pymunk"}
    return TraceSet.from_traces(text, name, traces, meta=meta)


def score_many(fsms: Sequence[FSM | str], mission: str | Mission, seeds: Sequence[int], *, steps: int | None = None,
               robots: int = DEFAULT_ROBOTS, executor: Executor | None = None, workers: int = 1,
               progress: Callable[[int], None] | None = None) -> np.ndarray:
    """Scores of every FSM on the same seeds, `(len(fsms), len(seeds))`: all runs share one executor.

    Only scores come back, so a file of hundreds of FSMs needs no memory for traces.
    """
    texts = [canonical_fsm(f) for f in fsms]
    steps = get_mission(mission).default_steps if steps is None else steps
    jobs = _jobs(texts, mission_key(mission), seeds, steps, robots, workers)
    scores = _execute(score_job, jobs, executor, workers, progress)
    return np.array(scores, dtype=np.float64).reshape(len(texts), len(seeds))


def _jobs(texts: Sequence[str], mission: str, seeds: Sequence[int], steps: int, robots: int,
          workers: int) -> list[SimJob]:
    if not texts or not seeds:
        raise MissionError("no FSM or no seeds to run")
    if workers < 1:
        raise MissionError(f"workers is {workers}, must be at least 1")
    if steps < 1:
        raise MissionError(f"steps is {steps}, must be at least 1")
    return [SimJob(text, mission, int(s), steps, robots) for text in texts for s in seeds]


def _execute(task: Callable[[SimJob], _T], jobs: list[SimJob], executor: Executor | None, workers: int,
             progress: Callable[[int], None] | None) -> list[_T]:
    """`task` of every job, in job order: serially, on `executor`, or on a pool of `workers` processes."""
    results: list[_T | None] = [None] * len(jobs)
    if executor is None and workers == 1:
        for k, job in enumerate(jobs):
            results[k] = task(job)
            if progress is not None:
                progress(k + 1)
        return results  # type: ignore[return-value]
    own = executor is None
    if own:  # compile (or load) the numba kernels once here, so forked workers inherit them
        simulate(jobs[0].fsm, jobs[0].mission, 0, steps=1, robots=min(jobs[0].robots, 2))
    pool = ProcessPoolExecutor(max_workers=min(workers, len(jobs))) if own else executor
    try:
        futures = {pool.submit(task, job): k for k, job in enumerate(jobs)}
        for done, future in enumerate(as_completed(futures), 1):
            results[futures[future]] = future.result()
            if progress is not None:
                progress(done)
    finally:
        if own:
            pool.shutdown(cancel_futures=True)
    return results  # type: ignore[return-value]
