"""Scores of FSMs on seeds for the search (`Measurer`): from disk when a run is there, else simulated, with the budget
charged once per (FSM, seed)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import Executor, as_completed

import numpy as np

from optimizer.config import SearchConfig
from optimizer.run_store import RunStore
from sim.trace import Trace, TraceSet


class Measurer:
    """Scores of FSMs on seeds: from disk when a run is there, else simulated (in one batch per call).

    The budget is charged once per (FSM, seed) the search asks for, whether it was simulated now or
    taken from disk, so a resumed search counts exactly as the original did; a run read off the
    current FSM's trace by `replay` (here or before a resume) is not simulated and costs nothing.
    """

    def __init__(self, config: SearchConfig, store: RunStore, executor: Executor | None) -> None:
        self.config, self.store, self.executor = config, store, executor
        self.budget_used = 0
        self.test_used = 0
        self.replayed = 0
        self._charged: set[tuple[str, int]] = set()
        self._tested: set[tuple[str, int]] = set()

    def scores(self, requests: Sequence[tuple[str, Sequence[int]]], *, charge: bool = True,
               test: bool = False, replay: Callable[[str, int], Trace | None] | None = None) -> list[np.ndarray]:
        """The scores of each (FSM text, seeds) request; missing runs are replayed if `replay` can, else
        simulated together."""
        jobs = []
        for text, seeds in requests:
            for seed in seeds:
                if self.store.score(text, seed) is None:
                    found = None if replay is None else replay(text, seed)
                    if found is None:
                        jobs.append((text, seed))
                    else:
                        self.store.put(text, seed, found, replayed=True)
                account = self._tested if test else self._charged
                if (charge or test) and (text, seed) not in account:
                    account.add((text, seed))
                    if test:
                        self.test_used += 1
                    elif self.store.replayed(text, seed):
                        self.replayed += 1
                    else:
                        self.budget_used += 1
        self._simulate(jobs, keep_traces=not test)
        return [np.array([self.store.score(text, s) for s in seeds], dtype=np.float64) for text, seeds in requests]

    def traces(self, text: str, seeds: Sequence[int]) -> TraceSet:
        """The full traces of an FSM; a run whose trace was pruned is simulated again (uncharged, identical)."""
        found = {s: self.store.trace(text, s) for s in seeds}
        self._simulate([(text, s) for s, t in found.items() if t is None], keep_traces=True)
        return TraceSet.from_traces(text, self.config.mission, [self.store.trace(text, s) for s in seeds])

    def _simulate(self, jobs: list[tuple[str, int]], keep_traces: bool) -> None:
        from sim import SimJob, run_job  # the engine (pymunk) only when simulating

        c = self.config
        sim_jobs = {SimJob(text, c.mission, seed, c.steps, c.robots): (text, seed)
                    for text, seed in dict.fromkeys(jobs)}
        if self.executor is None:
            for job, (text, seed) in sim_jobs.items():
                self.store.put(text, seed, run_job(job), keep_traces)
            return
        futures = {self.executor.submit(run_job, job): key for job, key in sim_jobs.items()}
        for future in as_completed(futures):  # each run is stored the moment it completes
            text, seed = futures[future]
            self.store.put(text, seed, future.result(), keep_traces)
