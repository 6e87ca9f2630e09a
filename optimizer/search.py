"""The design loop: mutate the current FSM, rank the neighbourhood with an estimator, simulate only the top-k.

Every simulation run is written to the run directory as soon as it completes and every estimate,
measurement and decision is appended to an event log (one JSON line each, flushed as written).
The loop is deterministic for a seed (iteration i draws from `default_rng([seed, i])`), so
resuming replays it, takes completed runs from disk instead of simulating them again, and reaches
the same result as an uninterrupted search.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import tomllib
from collections.abc import Callable, Sequence
from concurrent.futures import Executor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from optimizer.mutations import MIXES, OPERATORS, MutationContext, neighbourhood, random_design, transition_activity
from sim.errors import PfsmError
from sim.fsm import FSM, Variant, emit_fsm, parse_fsm
from sim.trace import Trace, TraceSet

LOG_VERSION = 1
RANKERS = ("random", "all", "oracle")  # besides every estimator name


@dataclass(frozen=True)
class SearchConfig:
    """Everything that determines a search; stored in the log so that `--resume` needs nothing else."""

    mission: str = "foraging"
    budget: int = 300  # total simulation runs, the initial FSM's included
    top_k: int = 3
    neighbours: int = 30
    runs: int = 30  # runs per measured FSM (the same seeds for every FSM: common random numbers)
    estimator: str = "dwis"  # an estimator name, or a ranker in RANKERS
    estimator_options: dict[str, Any] = field(default_factory=dict)
    rank_by: str = "estimate"  # or "lcb": the lower end of the estimator's bootstrap interval
    seed: int = 0
    steps: int = 2500
    robots: int = 20
    mix: str | dict[str, float] = "all"
    max_states: int = 4
    patience: int = 0  # iterations without improvement before stopping / restarting (0: never)
    restart: bool = False  # after `patience` failures, restart from a perturbed best instead of stopping
    initial: str | None = None  # AutoMoDe string; None: a random design

    def __post_init__(self) -> None:
        for name in ("budget", "top_k", "neighbours", "runs", "steps", "robots", "max_states"):
            if getattr(self, name) < 1:
                raise PfsmError(f"--{name.replace('_', '-')} must be at least 1, got {getattr(self, name)}")
        if self.patience < 0:
            raise PfsmError(f"--patience must be >= 0, got {self.patience}")
        if self.budget < self.runs:
            raise PfsmError(f"--budget {self.budget} is smaller than --runs {self.runs}: "
                            "not even the initial FSM can be measured")
        if self.rank_by not in ("estimate", "lcb"):
            raise PfsmError(f"--rank-by must be 'estimate' or 'lcb', got {self.rank_by!r}")
        if isinstance(self.mix, str) and self.mix not in MIXES:
            raise PfsmError(f"unknown operator mix {self.mix!r}; known: {', '.join(MIXES)}")
        if isinstance(self.mix, dict) and any(name not in OPERATORS for name in self.mix):
            raise PfsmError(f"unknown mutation operator in the mix; known: {', '.join(OPERATORS)}")
        if self.initial is not None:
            parse_fsm(self.initial, max_states=self.max_states)
        if self.estimator not in RANKERS:  # fail now, not after the initial FSM's simulations
            from estimators import list_estimators

            infos = {info["name"]: info for info in list_estimators()}
            if self.estimator not in infos:
                raise PfsmError(f"--estimator {self.estimator!r}: known are {', '.join([*infos, *RANKERS])}")
            allowed = {**infos[self.estimator]["options"], **infos[self.estimator]["common_options"]}
            unknown = sorted(set(self.estimator_options) - set(allowed))
            if unknown:
                raise PfsmError(f"estimator {self.estimator} has no option {', '.join(unknown)}; "
                                f"its options: {', '.join(allowed)}")
        elif self.estimator_options:
            raise PfsmError(f"ranker {self.estimator!r} takes no estimator options")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SearchConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise PfsmError(f"unknown search option(s) {unknown}; known: {', '.join(sorted(names))}")
        return cls(**data)

    @classmethod
    def from_toml(cls, path: str | Path, **overrides: Any) -> SearchConfig:
        """Read a TOML file of options (the same names as the fields); `overrides` win."""
        try:
            data = tomllib.loads(Path(path).read_text())
        except OSError as exc:
            raise PfsmError(f"{path}: cannot read ({exc.strerror})") from None
        except tomllib.TOMLDecodeError as exc:
            raise PfsmError(f"{path}: invalid TOML ({exc})") from None
        return cls.from_dict({**data, **overrides})


@dataclass(frozen=True)
class SearchResult:
    best_fsm: str
    best_mean: float
    budget_used: int
    iterations: int
    accepted: int
    reason: str  # why the search stopped
    estimator: str


# ---------------------------------------------------------------------------------------------
# Persistence: completed runs and the event log


class RunStore:
    """Completed simulation runs on disk, one small .npz each, keyed by (FSM, mission, steps, robots, seed)."""

    def __init__(self, root: Path, mission: str, steps: int, robots: int) -> None:
        self.root, self.mission, self.steps, self.robots = root, mission, steps, robots

    def _path(self, fsm_text: str, seed: int) -> Path:
        key = hashlib.sha256(f"{fsm_text}|{self.mission}|{self.steps}|{self.robots}".encode()).hexdigest()[:20]
        return self.root / key / f"{seed}.npz"

    def get(self, fsm_text: str, seed: int) -> Trace | None:
        path = self._path(fsm_text, seed)
        if not path.exists():
            return None
        return TraceSet.load(path, fsm=fsm_text, mission=self.mission).run(0)

    def put(self, fsm_text: str, seed: int, trace: Trace) -> None:
        path = self._path(fsm_text, seed)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        TraceSet.from_traces(fsm_text, self.mission, [trace]).save(tmp)
        os.replace(tmp, path)  # atomic: a crash never leaves a half-written run behind


class EventLog:
    """Append-only JSON lines; on resume, replayed events already in the file are checked, not rewritten."""

    def __init__(self, path: Path, listener: Callable[[dict], None] | None = None) -> None:
        self.path = path
        self.listener = listener
        self.existing: list[dict] = []
        if path.exists():
            lines = path.read_text().splitlines()
            for n, line in enumerate(lines, 1):
                try:
                    self.existing.append(json.loads(line))
                except json.JSONDecodeError:
                    if n == len(lines):  # a line cut by a crash: drop it, it will be replayed
                        break
                    raise PfsmError(f"{path}:{n}: corrupt event log line") from None
            with open(path, "w") as fh:  # rewrite without a possibly cut last line
                fh.writelines(json.dumps(e) + "\n" for e in self.existing)
        self.count = 0
        self._fh = open(path, "a")  # noqa: SIM115 (kept open for the search's lifetime)

    def emit(self, event: dict) -> None:
        if self.count < len(self.existing):
            if self.existing[self.count] != event:
                raise PfsmError(f"{self.path}: the search replayed differently from its log at event "
                                f"{self.count + 1} ({event.get('event')}); was the code changed?")
        else:
            self._fh.write(json.dumps(event) + "\n")
            self._fh.flush()
        self.count += 1
        if self.listener is not None:
            self.listener(event)

    def close(self) -> None:
        self._fh.close()


def read_config(out_dir: Path) -> SearchConfig:
    """The configuration stored in a run directory's log (for `--resume`)."""
    path = out_dir / "events.jsonl"
    try:
        first = json.loads(path.read_text().splitlines()[0])
    except (OSError, IndexError, json.JSONDecodeError):
        raise PfsmError(f"{out_dir}: no search log to resume (events.jsonl missing or empty)") from None
    if first.get("event") != "start" or first.get("version") != LOG_VERSION:
        raise PfsmError(f"{path}: not a pfsm search log of version {LOG_VERSION}")
    return SearchConfig.from_dict(first["config"])


# ---------------------------------------------------------------------------------------------
# The loop


class _Measurer:
    """Measures FSMs on the common seeds: from disk when a run is already there, else by simulation."""

    def __init__(self, config: SearchConfig, store: RunStore, executor: Executor | None, seeds: list[int]) -> None:
        self.config, self.store, self.executor, self.seeds = config, store, executor, seeds
        self.budget_used = 0
        self.cache: dict[str, TraceSet] = {}
        self.charged: set[str] = set()

    def measure(self, fsm_text: str, charge: bool = True) -> tuple[TraceSet, int]:
        """The TraceSet of an FSM and the runs charged to the budget (R the first time it is charged)."""
        if fsm_text not in self.cache:
            self.cache[fsm_text] = self._collect(fsm_text)
        cost = 0
        if charge and fsm_text not in self.charged:  # a replayed run counts as it did in the original search
            self.charged.add(fsm_text)
            cost = len(self.seeds)
        self.budget_used += cost
        return self.cache[fsm_text], cost

    def _collect(self, fsm_text: str) -> TraceSet:
        from sim import SimJob, run_job  # the engine (pymunk) only when simulating

        traces: dict[int, Trace] = {}
        missing = []
        for seed in self.seeds:
            trace = self.store.get(fsm_text, seed)
            if trace is None:
                missing.append(seed)
            else:
                traces[seed] = trace
        c = self.config
        jobs = [SimJob(fsm_text, c.mission, seed, c.steps, c.robots) for seed in missing]
        if self.executor is None:
            for job in jobs:
                traces[job.seed] = self._keep(job.seed, fsm_text, run_job(job))
        else:
            futures = {self.executor.submit(run_job, job): job for job in jobs}
            for future in as_completed(futures):
                job = futures[future]
                traces[job.seed] = self._keep(job.seed, fsm_text, future.result())
        return TraceSet.from_traces(fsm_text, c.mission, [traces[s] for s in self.seeds])

    def _keep(self, seed: int, fsm_text: str, trace: Trace) -> Trace:
        self.store.put(fsm_text, seed, trace)
        return trace


def _rank(config: SearchConfig, current: FSM, traces: TraceSet, variants: list[Variant],
          rng: np.random.Generator) -> tuple[list[int], list[dict]]:
    """Order of the neighbourhood (best first) and the per-candidate predictions to log."""
    info: list[dict] = [{"fsm": emit_fsm(v.fsm), "label": v.label} for v in variants]
    if config.estimator == "random":
        return [int(i) for i in rng.permutation(len(variants))], info
    if config.estimator in ("all", "oracle"):
        return list(range(len(variants))), info
    from estimators import estimate

    options = dict(config.estimator_options)
    if config.rank_by == "lcb":
        options["ci"] = True
    predictions = estimate(config.estimator, current, variants, traces, **options)
    keys = []
    for item, pred in zip(info, predictions, strict=True):
        item["prediction"] = float(pred.value)
        item["ess"] = None if pred.ess is None else float(pred.ess)
        if pred.interval is not None:
            item["interval"] = [float(pred.interval[0]), float(pred.interval[1])]
        keys.append(item["interval"][0] if config.rank_by == "lcb" else item["prediction"])
    order = sorted(range(len(variants)), key=lambda i: (-keys[i], i))  # stable: ties keep neighbourhood order
    return order, info


def search(config: SearchConfig, out_dir: str | Path, *, executor: Executor | None = None,
           on_event: Callable[[dict], None] | None = None) -> SearchResult:
    """Run (or resume, if `out_dir` holds a log of the same configuration) a local search."""
    from sim import derive_seeds

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if (out / "events.jsonl").exists() and read_config(out) != config:
        raise PfsmError(f"{out}: holds a search with another configuration; use another --out or --resume it")
    log = EventLog(out / "events.jsonl", on_event)
    try:
        return _search(config, out, log, executor, derive_seeds(config.seed, config.runs))
    finally:
        log.close()


def _search(config: SearchConfig, out: Path, log: EventLog, executor: Executor | None,
            seeds: Sequence[int]) -> SearchResult:
    c = config
    measurer = _Measurer(c, RunStore(out / "runs", c.mission, c.steps, c.robots), executor, list(seeds))
    log.emit({"event": "start", "version": LOG_VERSION, "config": c.to_dict(), "seeds": list(seeds)})

    def measure(fsm: FSM, iteration: int, role: str, label: str = "", charge: bool = True) -> TraceSet:
        text = emit_fsm(fsm, with_id=False)
        traces, cost = measurer.measure(text, charge)
        log.emit({"event": "measure", "iteration": iteration, "role": role, "fsm": text, "label": label,
                  "scores": traces.scores.tolist(), "mean": traces.mean_score,
                  "charged_runs": cost, "budget_used": measurer.budget_used})
        return traces

    start = parse_fsm(c.initial, max_states=c.max_states) if c.initial else \
        random_design(np.random.default_rng([c.seed, 0]), c.max_states)
    current = dataclasses.replace(start, id=None)
    current_traces = measure(current, 0, "initial")
    best, best_traces = current, current_traces
    iteration = accepted = stale = 0
    reason = "budget"
    while True:
        if measurer.budget_used + c.runs > c.budget:
            reason = "budget"
            break
        iteration += 1
        rng = np.random.default_rng([c.seed, iteration])
        ctx = MutationContext(max_states=c.max_states, activity=transition_activity(current_traces))
        variants = neighbourhood(current, rng, c.neighbours, mix=c.mix, context=ctx)
        if not variants:
            reason = "empty neighbourhood"
            break
        order, info = _rank(c, current, current_traces, variants, rng)
        if c.estimator == "oracle":  # experiments only: measure everything, off budget, rank by truth
            truth = [measure(v.fsm, iteration, "oracle", v.label, charge=False).mean_score for v in variants]
            order = sorted(range(len(variants)), key=lambda i: (-truth[i], i))
        log.emit({"event": "neighbourhood", "iteration": iteration, "ranker": c.estimator, "rank_by": c.rank_by,
                  "candidates": info, "order": order})
        k = len(variants) if c.estimator == "all" else c.top_k
        k = min(k, len(order), (c.budget - measurer.budget_used) // c.runs)
        measured = [(i, measure(variants[i].fsm, iteration, "candidate", variants[i].label)) for i in order[:k]]
        i_best, t_best = max(measured, key=lambda m: (m[1].mean_score, -order.index(m[0])))
        improved = t_best.mean_score > current_traces.mean_score
        log.emit({"event": "decision", "iteration": iteration, "accepted": improved,
                  "fsm": emit_fsm(variants[i_best].fsm), "label": variants[i_best].label,
                  "mean": t_best.mean_score, "current_mean": current_traces.mean_score,
                  "budget_used": measurer.budget_used,
                  "reason": (f"measured {t_best.mean_score:.4g} > current {current_traces.mean_score:.4g}"
                             if improved else
                             f"best of {k} measured {t_best.mean_score:.4g} <= current "
                             f"{current_traces.mean_score:.4g}")})
        if improved:
            current, current_traces = variants[i_best].fsm, t_best
            accepted += 1
            stale = 0
            if current_traces.mean_score > best_traces.mean_score:
                best, best_traces = current, current_traces
        else:
            stale += 1
        if c.patience and stale >= c.patience:
            if not c.restart:
                reason = f"no improvement in {c.patience} iterations"
                break
            if measurer.budget_used + c.runs > c.budget:
                reason = "budget"
                break
            current = _perturb(best, np.random.default_rng([c.seed, iteration, 1]), c)
            current_traces = measure(current, iteration, "restart", "perturbed best")
            log.emit({"event": "restart", "iteration": iteration, "fsm": emit_fsm(current),
                      "mean": current_traces.mean_score})
            stale = 0
    result = SearchResult(emit_fsm(best), best_traces.mean_score, measurer.budget_used, iteration, accepted,
                          reason, c.estimator)
    log.emit({"event": "end", **dataclasses.asdict(result)})
    return result


def _perturb(fsm: FSM, rng: np.random.Generator, c: SearchConfig, moves: int = 3) -> FSM:
    """A restart point: `moves` random mutations of the best FSM."""
    for _ in range(moves):
        found = neighbourhood(fsm, rng, 1, mix=c.mix, context=MutationContext(max_states=c.max_states))
        if found:
            fsm = found[0].fsm
    return fsm
