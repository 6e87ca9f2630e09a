"""The design loop: mutate the current FSM, rank the neighbourhood with an estimator, race the top-k.

Each iteration:

1. draws a neighbourhood of the current FSM and sorts every candidate by the evidence the
   current FSM's traces hold about it (`optimizer.evidence`): duplicates of an FSM already measured
   and no-ops (changes confined to states no run visited) are skipped without simulation;
2. ranks the *visible* candidates by the estimator's predicted improvement over the current
   (a paired bootstrap: `--rank-by`), and gives the *invisible* ones (behaviour changes, new
   states, the initial state: no importance weight sees them) an explicit share of the top-k,
   ranked at random, in turns over their operators (`--invisible-ranker per-operator`), by their
   operators' mean gain on the races so far (`--invisible-ranker history`) or by an estimator
   that does see them (`--invisible-ranker model`);
3. races the top-k on the common seeds (`optimizer.racing`): 2, then 5, then ... `--runs` seeds,
   dropping a candidate as soon as a paired test says it is worse than the current;
4. accepts the best survivor of the full `--runs` seeds if its mean beats the current's (or, a
   bounded number of times in a row, equals it: a sideways move off a plateau).

Without `--initial` the search starts from the winner of a race among `--population` random
designs, as irace's first iteration does. At the end, the start and the best FSM are measured
on `--test-runs` fresh seeds that no part of the search used: the gap to the search-seed mean
is the selection bias (winner's curse).

Nothing is lost: every run's score is appended to `scores.jsonl` and its trace written as it
completes; every estimate, measurement, drop and decision goes to an event log. The loop is
deterministic for a seed (iteration i draws from `default_rng([seed, i])`), so resuming replays
it, takes completed runs from disk, and reaches the same result as an uninterrupted search.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import math
import os
import shutil
import signal
import threading
import time
import tomllib
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import Executor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from optimizer.evidence import CLOSED, FLAT, INVISIBLE, VISIBLE, judge, predict_visible
from optimizer.mutations import (
    MIXES,
    OPERATORS,
    MutationContext,
    neighbourhood,
    observation_counts,
    operator_of,
    random_design,
    transition_activity,
)
from optimizer.racing import paired_worse_p, race_stages
from sim.errors import PfsmError
from sim.fsm import FSM, Variant, emit_fsm, parse_fsm, state_index_map
from sim.missions import get_mission
from sim.trace import Trace, TraceSet
from sim.version import SIMULATOR_VERSION

LOG_VERSION = 2
RANKERS = ("random", "all", "oracle")  # besides every estimator name
#: what the visible slots rank by, from `optimizer.evidence.predict_visible`'s fields: the point delta, expected gain,
#: probability of improvement, lower bound, or spread (the width of delta's bootstrap interval: how far the change
#: moves the traces' weights, whatever the sign; a race keeps the best and drops the bad cheaply, so it gains from
#: the candidates most likely to differ from the current: benchmarks/ranking_probe.py)
RANK_BY = {"estimate": lambda c: c["delta"], "ei": lambda c: c["expected_gain"], "p-improve": lambda c: c["p_improve"],
           "lcb": lambda c: c["lower"], "spread": lambda c: c["upper"] - c["lower"]}
PROGRESS = ("fresh", "accepted")
#: `--invisible-ranker` orders besides an estimator: a random order of the pool, or one that gives the slots to the
#: operators in turn (a random order of the operators, a random candidate of each): drawn uniformly, the share
#: went mostly to behaviour-parameter changes, the operator that spawns the most invisible candidates and buys
#: the least per run, and seldom to new states, which buy the most (benchmarks/ranker_in_search.py, section 4); in
#: turns it raced no more new states from elite 947 (benchmarks/search_efficiency.py, arm cued-ops: not better)
#: "history" ranks the pool by its operators' track record in this search (`history_order`): the search's form of
#: the local-search reports' operator rankings (benchmarks/thesis_experiments.py, OPERATOR_RANKINGS)
BLIND_ORDERS = ("random", "per-operator", "history")
SHARE_POOLS = ("invisible", "open")
#: options added to SearchConfig after logs of this LOG_VERSION were written, with the value that reproduces how
#: those searches ran: `--resume` of an older log continues the search it started, whatever the default is now
ADDED_FIELDS: dict[str, Any] = {"share_pool": "invisible"}
IDLE_LIMIT = 25  # iterations in a row with nothing to race (all duplicates or no-ops) before stopping
TEST_MASTER = 2_147_483_647  # test seeds: derive_seeds(TEST_MASTER, n), the same for every search


@dataclass(frozen=True)
class SearchConfig:
    """Everything that determines a search; stored in the log so that `--resume` needs nothing else."""

    mission: str = "foraging"
    budget: int = 1000  # simulation runs the search may spend (the test runs at the end are extra)
    top_k: int = 6
    neighbours: int = 30
    runs: int = 10  # seeds an FSM must be measured on to be accepted (the same for every FSM)
    estimator: str = "dwis"  # an estimator name, or a ranker in RANKERS
    estimator_options: dict[str, Any] = field(default_factory=dict)
    #: see RANK_BY; the first ranked slot by the probability of improvement, the second by the width of the predicted
    #: gain's interval (a race profits from large changes, and D_WIS tells their sign: its point delta predicts what
    #: these picks then measure in every mission); the one ranking that met the elite target over 10 seeds
    #: (benchmarks/search_efficiency.py, arm cued-turns; the eleventh run)
    rank_by: str = "p-improve+spread"
    invisible_slots: int = 4  # of the top-k, for what the estimator cannot see (they buy more: ranker_in_search.py)
    invisible_ranker: str = "random"  # or "per-operator" (BLIND_ORDERS), or an estimator that sees them, e.g. "model"
    #: where the invisible share's slots draw from: "invisible" (the candidates the estimator cannot see) or
    #: "open" (at random over every open candidate the ranked slots left, visible ones included, as the
    #: random ranker draws: benchmarks/ranking_probe.py found no group, visible or invisible, that adds more
    #: to a race than another, and the top D_WIS predictions adding least)
    share_pool: str = "invisible"
    race_first: int = 2  # seeds of a race's first stage (0: no racing, every candidate on all --runs)
    race_alpha: float = 0.5  # level of the paired test that drops a candidate (0.5: as soon as it is behind)
    accept_alpha: float = 1.0  # level of the paired test a race winner must pass to count (1: any higher mean)
    population: int = 32  # random designs raced for the start when there is no --initial
    sideways: int = 3  # most consecutive sideways moves (a candidate equal to the current)
    restart_designs: int = 4  # perturbations of the best raced for a restart point (one is usually far worse)
    #: restarts 1, 1 + n, 1 + 2n, ... start from a race among --population new random designs instead of
    #: perturbations of the best, as irace samples afresh (0: never); an elite is a deep local optimum of the
    #: single mutations, and climbs from random designs reached above it (benchmarks/search_efficiency.py)
    diversify: int = 0
    rebaseline: bool = True  # measure each new current on fresh seeds: its selecting seeds flatter it
    #: read a candidate's run off the current's trace of the same seed where it provably does the same
    #: (sim.replay): such runs cost no simulation and no budget, and a candidate that is the current on
    #: every seed is not raced (half the elite search's runs went to those: benchmarks/search_efficiency.py)
    replay: bool = True
    #: with replay, also read off the current's trace a candidate that changes only parameters the runs
    #: could not tell: the same module as simulated, a parameter that never acted on that seed, or an
    #: exploration walk length under which every turn there lasts as it did (sim.replay); such changes took
    #: a fifth of the elite search's runs (off: the benchmark's param-twins arm did not show a score gain)
    replay_params: bool = False
    #: drop a raced candidate once its runs on every seed so far are the current's, bit for bit: a change that
    #: did not act there (an exploration walk length that never mattered) would only be raced on to a tie
    #: (off by default while benchmarks/search_efficiency.py compares it)
    drop_copies: bool = False
    seed: int = 0
    steps: int | None = None  # None: the mission's default_steps (set when the config is made)
    robots: int = 20
    #: the operator mix (optimizer.mutations.MIXES); "cued" draws new states entered on an occasional cue of
    #: their source: from elite 947 it lifted the median test score from 40.3 to 49.9 (benchmarks/search_efficiency.py)
    mix: str | dict[str, float] = "cued"
    max_states: int = 4
    patience: int = 8  # iterations without progress before restarting / stopping (0: never)
    #: what counts as progress for --patience: "fresh" (a new current whose fresh-seed mean beats every
    #: earlier current of this climb) or "accepted" (any accepted improvement, which noise also gives)
    progress: str = "fresh"
    restart: bool = True  # after `patience` failures, restart from a perturbed best instead of stopping
    initial: str | None = None  # AutoMoDe string; None: the winner of a race among random designs
    #: the best currents by fresh-seed mean (and the start) measured again at the end on 2 x --runs new
    #: seeds, the best of them returned: the best fresh mean of many currents flatters it (0: no final)
    finalists: int = 0
    test_runs: int = 30  # fresh seeds for the final score of the start and the best FSM (0: none)

    def __post_init__(self) -> None:
        mission = get_mission(self.mission)  # an unknown or broken mission fails here, in one line
        if self.steps is None:
            object.__setattr__(self, "steps", mission.default_steps)
        for name in ("budget", "top_k", "neighbours", "runs", "steps", "robots", "max_states", "population",
                     "restart_designs"):
            if getattr(self, name) < 1:
                raise PfsmError(f"--{name.replace('_', '-')} must be at least 1, got {getattr(self, name)}")
        for name in ("patience", "invisible_slots", "race_first", "sideways", "test_runs", "finalists", "diversify"):
            if getattr(self, name) < 0:
                raise PfsmError(f"--{name.replace('_', '-')} must be >= 0, got {getattr(self, name)}")
        if not 0 < self.race_alpha < 1:
            raise PfsmError(f"--race-alpha must be strictly between 0 and 1, got {self.race_alpha}")
        if not 0 < self.accept_alpha <= 1:
            raise PfsmError(f"--accept-alpha must be in (0, 1], got {self.accept_alpha}")
        if self.budget < self.runs:
            raise PfsmError(f"--budget {self.budget} is smaller than --runs {self.runs}: "
                            "not even the initial FSM can be measured")
        if self.budget - self.final_reserve < self.runs:
            raise PfsmError(f"--budget {self.budget} leaves less than --runs {self.runs} once --finalists "
                            f"{self.finalists} take their {self.final_reserve} runs")
        if self.progress not in PROGRESS:
            raise PfsmError(f"--progress must be one of {', '.join(PROGRESS)}, got {self.progress!r}")
        if not all(key in RANK_BY for key in self.rank_by.split("+")):
            raise PfsmError(f"--rank-by must be one of {', '.join(RANK_BY)}, or several joined by '+' (the ranked "
                            f"slots take turns), got {self.rank_by!r}")
        if isinstance(self.mix, str) and self.mix not in MIXES:
            raise PfsmError(f"unknown operator mix {self.mix!r}; known: {', '.join(MIXES)}")
        if isinstance(self.mix, dict) and any(name not in OPERATORS for name in self.mix):
            raise PfsmError(f"unknown mutation operator in the mix; known: {', '.join(OPERATORS)}")
        if self.initial is not None:
            parse_fsm(self.initial, max_states=self.max_states)
        if self.seed == TEST_MASTER:
            raise PfsmError(f"--seed {TEST_MASTER} is reserved: it derives the test seeds")
        if self.share_pool not in SHARE_POOLS:
            raise PfsmError(f"--share-pool must be one of {', '.join(SHARE_POOLS)}, got {self.share_pool!r}")
        if self.share_pool == "open" and self.invisible_ranker != "random":
            raise PfsmError("--share-pool open draws its slots at random: it takes no --invisible-ranker")
        if self.invisible_ranker not in BLIND_ORDERS:
            _check_estimator("--invisible-ranker", self.invisible_ranker, {})
        if self.estimator not in RANKERS:  # fail now, not after the initial FSM's simulations
            _check_estimator("--estimator", self.estimator, self.estimator_options)
        elif self.estimator_options:
            raise PfsmError(f"ranker {self.estimator!r} takes no estimator options")

    @property
    def final_reserve(self) -> int:
        """Runs kept back for the finalists: each of them and the start on 2 x --runs seeds."""
        return (self.finalists + 1) * 2 * self.runs if self.finalists else 0

    @property
    def loop_budget(self) -> int:
        """The runs the loop may spend before the finalists."""
        return self.budget - self.final_reserve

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


def slot_counts(n_seen: int, n_blind: int, k: int, share: int) -> tuple[int, int]:
    """How many of the k slots go to the ranked visible candidates and to the invisible pool (of n_seen and
    n_blind candidates): the pool gets up to `share`, the estimator keeps at least one slot whenever it sees a
    candidate (it is the point of the loop), and a pool with too few candidates leaves its slots to the other."""
    blind = min(share, n_blind, k - 1 if n_seen else k)
    seen = min(k - blind, n_seen)
    return seen, min(k - seen, n_blind)


def _check_estimator(flag: str, name: str, options: dict[str, Any]) -> None:
    from estimators import check_options, list_estimators

    infos = {info["name"]: info for info in list_estimators()}
    if name not in infos:
        known = [*infos, *RANKERS] if flag == "--estimator" else [*infos, *BLIND_ORDERS]
        raise PfsmError(f"{flag} {name!r}: known are {', '.join(known)}")
    check_options(name, options)  # every option's name and value (window=0, impossible='skip'), before any run


@dataclass(frozen=True)
class SearchResult:
    best_fsm: str
    best_mean: float  # on the search's seeds: biased upwards, it selected the FSM
    best_test_mean: float | None  # on --test-runs fresh seeds: the honest score
    start_fsm: str
    start_mean: float
    start_test_mean: float | None
    budget_used: int  # runs simulated for the search
    test_runs_used: int  # runs simulated on the test seeds (not in the budget)
    replayed_runs: int  # candidate runs read off the current's traces (sim.replay): free, not in the budget
    iterations: int
    accepted: int
    reason: str  # why the search stopped
    estimator: str
    # the estimator's track record in this search: Spearman between the predicted gain of the candidates it
    # put in the race and their measured gain on the race's first stage (every raced candidate reaches it:
    # no survival bias); None when fewer than 3 candidates or a constant side
    ranker_spearman: float | None = None
    ranker_candidates: int = 0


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


def fresh_seeds(n: int) -> list[int]:
    """The fresh seeds of the final scores: the same for every search, so searches compare on them."""
    from sim import derive_seeds

    return derive_seeds(TEST_MASTER, n)


# ---------------------------------------------------------------------------------------------
# Persistence: completed runs and the event log


@contextlib.contextmanager
def _ctrl_c_deferred() -> Iterator[None]:
    """Hold a Ctrl-C (SIGINT) until the block is done, then raise it: a run is stored whole or not at all.

    A KeyboardInterrupt inside numpy's zip writer made the writer's cleanup raise a ValueError in its
    place, so the CLI printed a traceback instead of its resume hint. Only the main thread can set a
    signal handler; elsewhere the block runs as it is.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[tuple[int, Any]] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: caught.append((signum, frame)))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught and callable(previous):
        previous(*caught[0])  # Python's default handler raises KeyboardInterrupt here
    elif caught and previous == signal.SIG_DFL:
        signal.raise_signal(signal.SIGINT)


class RunStore:
    """Completed runs on disk: every score in `scores.jsonl` (appended, flushed), traces in `runs/<key>/<seed>.npz`.

    A trace is kept only while its FSM may still become the current one: `prune` deletes the
    traces of an FSM that lost (its scores stay), so a long search needs disk for its currents only.
    """

    def __init__(self, root: Path, mission: str, steps: int, robots: int) -> None:
        self.root, self.mission, self.steps, self.robots = root, mission, steps, robots
        self._scores: dict[tuple[str, int], float] = {}
        self._replayed: set[tuple[str, int]] = set()  # runs read off another FSM's trace (sim.replay), not simulated
        path = root / "scores.jsonl"
        root.mkdir(parents=True, exist_ok=True)
        if path.exists():
            for line in path.read_text().splitlines():
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError:  # a line cut by a crash: its run is redone (or read from its .npz)
                    continue
                self._scores[(rec["key"], rec["seed"])] = rec["score"]
                if rec.get("replayed"):
                    self._replayed.add((rec["key"], rec["seed"]))
        self._fh = open(path, "a")  # noqa: SIM115 (kept open for the search's lifetime)

    def key(self, fsm_text: str) -> str:
        return hashlib.sha256(f"{fsm_text}|{self.mission}|{self.steps}|{self.robots}".encode()).hexdigest()[:20]

    def _path(self, fsm_text: str, seed: int) -> Path:
        return self.root / "runs" / self.key(fsm_text) / f"{seed}.npz"

    def score(self, fsm_text: str, seed: int) -> float | None:
        found = self._scores.get((self.key(fsm_text), seed))
        if found is None:  # killed between writing a trace and its score line
            trace = self.trace(fsm_text, seed)
            if trace is not None:
                self._append(fsm_text, seed, trace.score)
                return trace.score
        return found

    def trace(self, fsm_text: str, seed: int) -> Trace | None:
        path = self._path(fsm_text, seed)
        if not path.exists():
            return None
        return TraceSet.load(path, fsm=fsm_text, mission=self.mission).run(0)

    def replayed(self, fsm_text: str, seed: int) -> bool:
        return (self.key(fsm_text), seed) in self._replayed

    def put(self, fsm_text: str, seed: int, trace: Trace, keep_trace: bool = True, replayed: bool = False) -> None:
        with _ctrl_c_deferred():
            self._put(fsm_text, seed, trace, keep_trace, replayed)

    def _put(self, fsm_text: str, seed: int, trace: Trace, keep_trace: bool, replayed: bool) -> None:
        if replayed:  # the score line first: a kill before the trace is written loses only the trace, which
            self._append(fsm_text, seed, trace.score, replayed)  # `_Measurer.traces` simulates (identical)
        if keep_trace:
            path = self._path(fsm_text, seed)
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp")
            TraceSet.from_traces(fsm_text, self.mission, [trace]).save(tmp)
            os.replace(tmp, path)  # atomic: a crash never leaves a half-written run behind
        if not replayed:
            self._append(fsm_text, seed, trace.score)

    def _append(self, fsm_text: str, seed: int, score: float, replayed: bool = False) -> None:
        key = self.key(fsm_text)
        self._scores[(key, seed)] = score
        record = {"key": key, "seed": seed, "score": score}
        if replayed:
            self._replayed.add((key, seed))
            record["replayed"] = True
        self._fh.write(json.dumps(record) + "\n")
        self._fh.flush()

    def prune(self, fsm_text: str) -> None:
        shutil.rmtree(self.root / "runs" / self.key(fsm_text), ignore_errors=True)

    def close(self) -> None:
        self._fh.close()


class EventLog:
    """Append-only JSON lines; on resume, replayed events already in the file are checked, not rewritten.

    A trailing `paused` event (a stop by --time-limit) is dropped on reading: the resumed search
    continues from where it paused.
    """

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
            while self.existing and self.existing[-1].get("event") == "paused":
                self.existing.pop()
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
    written_by = first.get("simulator", 1)  # logs before the field were version 1's
    if written_by != SIMULATOR_VERSION:
        raise PfsmError(f"{path}: its runs come from pfsm's simulator version {written_by}, and this pfsm's is "
                        f"{SIMULATOR_VERSION} (docs/simulator.md): runs of the two do not mix; start a new search")
    return SearchConfig.from_dict({**ADDED_FIELDS, **first["config"]})


# ---------------------------------------------------------------------------------------------
# Measuring


class _Measurer:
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


class _Paused(Exception):
    """The --time-limit was reached: stop where the search is, resumable."""


# ---------------------------------------------------------------------------------------------
# The loop


@dataclass
class _Entry:
    """A candidate in a race."""

    fsm: FSM
    text: str
    label: str
    slot: str
    scores: np.ndarray = field(default_factory=lambda: np.zeros(0))
    dropped: bool = False
    variant: Variant | None = None  # a neighbour of the current: its runs may be replayed (sim.replay)
    predicted: float | None = None  # the ranker's predicted gain over the current (its visible slots)


class _Search:
    def __init__(self, config: SearchConfig, out: Path, log: EventLog, executor: Executor | None,
                 deadline: float | None) -> None:
        self.c, self.log, self.deadline = config, log, deadline
        self.epoch = 0
        self.seeds = self._epoch_seeds(0)
        self.used_seeds = set(self.seeds)
        self.store = RunStore(out, config.mission, config.steps, config.robots)
        self.m = _Measurer(config, self.store, executor)
        self.known: set[str] = set()  # every FSM measured so far (canonical text)
        self.iteration = 0
        self._twin: tuple[FSM, dict[int, Trace]] | None = None  # the current FSM and its run of each seed
        self._draws: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # transition draws of the current seeds
        self.track: list[tuple[float, float]] = []  # (predicted, first-stage measured) gain of ranked candidates
        #: operator -> first-stage gain / the current's mean there, of every candidate raced (`history_order`)
        self.operator_gains: dict[str, list[float]] = {}

    def _epoch_seeds(self, epoch: int) -> list[int]:
        """The common seeds of an epoch: the next --runs children of the search's seed sequence."""
        from sim import derive_seeds

        return derive_seeds(self.c.seed, self.c.runs * (epoch + 1))[self.c.runs * epoch:]

    # -- measurement events ------------------------------------------------------------------

    def _measure(self, entries: list[_Entry], n: int, role: str, charge: bool = True) -> None:
        """Bring every entry to n seeds, one event per entry (in entry order: deterministic)."""
        scores = self.m.scores([(e.text, self.seeds[:n]) for e in entries], charge=charge,
                               replay=self._replayer(entries))
        for e, s in zip(entries, scores, strict=True):
            replayed = sum(self.store.replayed(e.text, seed) for seed in self.seeds[len(e.scores):n])
            new_runs = n - len(e.scores) - replayed
            e.scores = s
            self.known.add(e.text)
            self.log.emit({"event": "measure", "iteration": self.iteration, "role": role, "fsm": e.text,
                           "label": e.label, "slot": e.slot, "scores": s.tolist(), "mean": float(s.mean()),
                           "epoch": self.epoch, "runs": n, "new_runs": new_runs if charge else 0,
                           "replayed": replayed, "budget_used": self.m.budget_used})

    # -- coupled replay (sim.replay) ---------------------------------------------------------

    def _draws_of(self, seed: int) -> tuple[np.ndarray, np.ndarray]:
        if seed not in self._draws:
            from sim.engine import transition_draws

            self._draws = {s: d for s, d in self._draws.items() if s in self.seeds}  # this epoch's only
            self._draws[seed] = transition_draws(self.c.mission, seed, self.c.steps, self.c.robots)
        return self._draws[seed]

    def _replay(self, variant: Variant, seed: int) -> Trace | None:
        """The variant's run of `seed`, read off the current's, when it provably is that run; else None."""
        from sim.replay import replay_variant

        current, runs = self._twin
        return (replay_variant(runs[seed], current, variant, self._draws_of(seed), params=self.c.replay_params)
                if seed in runs else None)

    def _is_copy(self, e: _Entry, n: int) -> bool:
        """Whether the candidate's runs on the first n seeds are the current's (states relabelled), bit for bit."""
        if e.variant is None or self._twin is None:
            return False
        runs = self._twin[1]
        if not all(seed in runs and self.store.score(e.text, seed) == runs[seed].score for seed in self.seeds[:n]):
            return False
        relabel = state_index_map(e.variant.state_map)
        mine_all = self.m.traces(e.text, self.seeds[:n])  # a trace lost to a kill is simulated again (identical)
        for i, seed in enumerate(self.seeds[:n]):
            mine, theirs = mine_all.run(i), runs[seed]
            same = [(mine.state, relabel[theirs.state]), (mine.next_state, relabel[theirs.next_state]),
                    (mine.neighbours, theirs.neighbours), (mine.ground, theirs.ground),
                    (mine.objective, theirs.objective)]
            if not all(np.array_equal(a, b) for a, b in same):
                return False
        return True

    def _replayer(self, entries: list[_Entry]) -> Callable[[str, int], Trace | None] | None:
        variants = {e.text: e.variant for e in entries if e.variant is not None}
        if not self.c.replay or self._twin is None or not variants:
            return None
        return lambda text, seed: self._replay(variants[text], seed) if text in variants else None

    def _rebaseline(self, entry: _Entry) -> np.ndarray:
        """A new current, measured on the next epoch's fresh seeds (when the budget allows).

        The seeds that made it win flatter it (winner's curse): compared against that inflated
        mean, candidates as good as it would all lose and the search would stall on lucky seeds.
        """
        c = self.c
        if not c.rebaseline or self.m.budget_used + c.runs > c.loop_budget:
            return entry.scores
        self.epoch += 1
        self.seeds = self._epoch_seeds(self.epoch)
        self.used_seeds |= set(self.seeds)
        fresh = _Entry(entry.fsm, entry.text, entry.label, "baseline")
        self._measure([fresh], c.runs, "baseline")
        self.log.emit({"event": "baseline", "iteration": self.iteration, "epoch": self.epoch, "seeds": self.seeds,
                       "fsm": entry.text, "selected_mean": float(entry.scores.mean()),
                       "mean": float(fresh.scores.mean()), "budget_used": self.m.budget_used})
        return fresh.scores

    def _check_time(self) -> None:
        if self.deadline is not None and time.monotonic() > self.deadline:
            raise _Paused

    def _race(self, entries: list[_Entry], role: str, reference: np.ndarray | None) -> list[_Entry]:
        """Race `entries` stage by stage; against `reference` scores, or (None) against the leader.

        Returns the survivors, each measured on all --runs seeds.
        """
        c = self.c
        alive = list(entries)
        for stage, n in enumerate(race_stages(c.runs, c.race_first)):
            if reference is not None:  # the start's race always finishes: there is nothing to report before
                self._check_time()
            self._measure(alive, n, role)
            if stage == 0 and reference is not None:
                gain = [float(np.mean(e.scores - reference[:n])) for e in alive]
                self.track += [(e.predicted, g) for e, g in zip(alive, gain, strict=True) if e.predicted is not None]
                if (base := float(np.mean(reference[:n]))) != 0:
                    for e, g in zip(alive, gain, strict=True):
                        self.operator_gains.setdefault(operator_of(e.label), []).append(g / abs(base))
            if n == c.runs:
                break
            if reference is None:  # a population race: the leader is the reference; equal score vectors
                leader = max(alive, key=lambda e: e.scores.mean())  # add nothing, keep the first
                seen: set[bytes] = set()
                for e in alive:
                    key = e.scores.tobytes()
                    if key in seen:
                        self._drop(e, n, 0.0, "equal on every seed so far to a design still in the race")
                    seen.add(key)
                alive = [e for e in alive if not e.dropped]
                ref_of = {id(e): leader.scores for e in alive if e is not leader}
            else:
                if c.drop_copies:
                    for e in alive:
                        if self._is_copy(e, n):
                            self._drop(e, n, 1.0, "its runs on every seed so far are the current's, bit for bit")
                    alive = [e for e in alive if not e.dropped]
                ref_of = {id(e): reference[:n] for e in alive}
            for e in alive:
                if id(e) in ref_of:
                    p = paired_worse_p(e.scores, ref_of[id(e)])
                    if p < c.race_alpha:
                        against = "leader" if reference is None else "current"
                        self._drop(e, n, p, f"paired t-test: worse than the {against} (p = {p:.3g} < {c.race_alpha})")
            alive = [e for e in alive if not e.dropped]
        return alive

    def _drop(self, e: _Entry, n: int, p: float, why: str) -> None:
        e.dropped = True
        self.log.emit({"event": "drop", "iteration": self.iteration, "fsm": e.text, "label": e.label,
                       "slot": e.slot, "runs": n, "p": p, "mean": float(e.scores.mean()), "reason": why})

    # -- selection ---------------------------------------------------------------------------

    def _select(self, current: FSM, traces: TraceSet, variants: list[Variant], rng: np.random.Generator,
                k: int) -> tuple[list[dict], list[tuple[int, str]]]:
        """Every candidate's evidence and prediction (to log), and the (index, slot) of those to race."""
        c = self.c
        info = judge(current, variants, traces, self.known,
                     lambda v: c.replay and all(self._replay(v, seed) is not None for seed in self.seeds))
        open_ = [i for i, item in enumerate(info) if item["evidence"] not in CLOSED]
        if c.estimator in RANKERS:
            if c.estimator == "random":
                order = [open_[j] for j in rng.permutation(len(open_))]
            elif c.estimator == "all":
                order = open_
            else:  # oracle: everything measured on all seeds, off budget, and ranked by the truth
                truth = self.m.scores([(info[i]["fsm"], self.seeds) for i in open_], charge=False)
                for i, t in zip(open_, truth, strict=True):
                    info[i]["truth"] = float(t.mean())
                order = sorted(open_, key=lambda i: (-info[i]["truth"], i))
            return info, [(i, c.estimator) for i in order[:k]]
        predict_visible(info, current, variants, traces, c.estimator, c.estimator_options)
        seen = ranked_in_turns([i for i in open_ if info[i]["evidence"] == VISIBLE], info, c.rank_by.split("+"))
        if c.share_pool == "open":  # the ranked slots first, the share at random over every other open candidate
            ranked = seen[:max(k - c.invisible_slots, 1)]
            rest = [i for i in open_ if i not in ranked]
            rest = [rest[j] for j in rng.permutation(len(rest))]
            return info, [(i, "visible") for i in ranked] + [(i, "open") for i in rest[:k - len(ranked)]]
        blind = [i for i in open_ if info[i]["evidence"] in (INVISIBLE, FLAT)]
        if c.invisible_ranker == "random" or not blind:
            blind = [blind[j] for j in rng.permutation(len(blind))]
        elif c.invisible_ranker == "per-operator":
            blind = per_operator_order(blind, [operator_of(info[i]["label"]) for i in blind], rng)
        elif c.invisible_ranker == "history":
            ops = [operator_of(info[i]["label"]) for i in blind]
            means = {op: float(np.mean(g)) for op, g in self.operator_gains.items()}
            for i, op in zip(blind, ops, strict=True):  # logged: what ranked it (None: its operator not raced yet)
                info[i]["operator_gain"] = means.get(op)
            blind = history_order(blind, ops, means, rng)
        else:
            from estimators import estimate

            for i, pred in zip(blind, estimate(c.invisible_ranker, current, [variants[i] for i in blind], traces),
                               strict=True):
                info[i]["blind_prediction"] = float(pred.value)
            blind = sorted(blind, key=lambda i: (-info[i]["blind_prediction"], i))
        n_seen, n_blind = slot_counts(len(seen), len(blind), k, c.invisible_slots)
        return info, [(i, "visible") for i in seen[:n_seen]] + [(i, "invisible") for i in blind[:n_blind]]

    # -- the loop ----------------------------------------------------------------------------

    def _start(self) -> tuple[FSM, np.ndarray]:
        c = self.c
        if c.initial:
            start = dataclasses.replace(parse_fsm(c.initial, max_states=c.max_states), id=None)
            entry = _Entry(start, emit_fsm(start, with_id=False), "initial", "initial")
            self._measure([entry], c.runs, "initial")
            return start, entry.scores
        rng = np.random.default_rng([c.seed, 0])
        entries = self._designs(lambda: random_design(rng, c.max_states), c.population, 50, "random design",
                                "population")
        winner = self._race_designs(entries, "population")
        self.log.emit({"event": "population", "size": len(entries), "fsm": winner.text, "label": winner.label,
                       "scores": winner.scores.tolist(), "mean": float(winner.scores.mean()),
                       "budget_used": self.m.budget_used})
        return winner.fsm, self._rebaseline(winner)

    def _designs(self, draw: Callable[[], FSM], size: int, tries: int, label: str, slot: str) -> list[_Entry]:
        """Up to `size` distinct designs never measured before (`tries` draws each), to race for a start point.

        At most as many as could all run to the end of the race within the budget.
        """
        size = max(1, min(size, (self.c.loop_budget - self.m.budget_used) // self.c.runs))
        entries: dict[str, _Entry] = {}
        for _ in range(tries * size):
            if len(entries) == size:
                break
            fsm = draw()
            text = emit_fsm(fsm, with_id=False)
            if text not in self.known:
                entries.setdefault(text, _Entry(fsm, text, f"{label} {len(entries)}", slot))
        return list(entries.values())

    def _race_designs(self, entries: list[_Entry], role: str) -> _Entry:
        """The winner of a race among designs (each against the leader); the losers' traces are pruned."""
        winner = max(self._race(entries, role, None), key=lambda e: e.scores.mean())
        for e in entries:
            if e is not winner:
                self.store.prune(e.text)
        return winner

    def run(self) -> SearchResult:
        c = self.c
        self.log.emit({"event": "start", "version": LOG_VERSION, "simulator": SIMULATOR_VERSION, "config": c.to_dict(),
                       "seeds": self.seeds})
        self.accepted = self.restarts = 0
        try:
            current, scores = self._start()
            self.start = (current, scores)
            self._set_best(current, scores)
            self.currents = {}
            self._record_current(current, scores)
            self._loop(current, scores)
            reason = self.reason
            self._final()
        except _Paused:
            reason = "time limit"
        return self._finish(reason)

    def _loop(self, current: FSM, scores: np.ndarray) -> None:
        c = self.c
        traces = self.m.traces(emit_fsm(current, with_id=False), self.seeds)
        stale = sideways = idle = 0
        climb_best = float(scores.mean())  # the best fresh-seed mean of this climb (since the start or a restart)
        while True:
            self._check_time()
            if self.m.budget_used + c.runs > c.loop_budget:
                self.reason = "budget"
                return
            self.iteration += 1
            rng = np.random.default_rng([c.seed, self.iteration])
            self._twin = (current, {seed: traces.run(i) for i, seed in enumerate(self.seeds)})
            ctx = MutationContext(max_states=c.max_states, activity=transition_activity(traces),
                                  observations=observation_counts(traces))
            variants = neighbourhood(current, rng, c.neighbours, mix=c.mix, context=ctx)
            room = (c.loop_budget - self.m.budget_used) // c.runs  # candidates that could all run to the end
            k = room if c.estimator == "all" else min(c.top_k, room)
            info, chosen = self._select(current, traces, variants, rng, k)
            self.log.emit({"event": "neighbourhood", "iteration": self.iteration, "ranker": c.estimator,
                           "rank_by": c.rank_by, "candidates": info, "chosen": [i for i, _ in chosen],
                           "slots": [s for _, s in chosen]})
            entries = [_Entry(variants[i].fsm, info[i]["fsm"], variants[i].label, slot, variant=variants[i],
                              predicted=info[i]["delta"] if slot == "visible" else None)
                       for i, slot in chosen]
            survivors = self._race(entries, "candidate", scores) if entries else []
            winner = max(survivors, key=lambda e: e.scores.mean(), default=None)  # first of equals
            # the winner is the best of several noisy means: with accept_alpha < 1 it must also pass a
            # one-sided paired t-test against the current, which cuts the winner's-curse acceptances
            improved = bool(winner is not None and winner.scores.mean() > scores.mean()
                            and (c.accept_alpha >= 1 or paired_worse_p(scores, winner.scores) < c.accept_alpha))
            level = bool(winner is not None and not improved and winner.scores.mean() == scores.mean())
            move = improved or (level and sideways < c.sideways)
            if winner is None:
                why = (f"all {len(entries)} raced candidates dropped" if entries else
                       "no candidate to race: every neighbour a duplicate, a no-op or the current on every seed")
            else:
                diff = winner.scores.mean() - scores.mean()
                why = (f"paired improvement {diff:+.4g} over {c.runs} seeds" if improved else
                       f"best survivor {diff:+.4g} over {c.runs} seeds, not significant at {c.accept_alpha}"
                       if diff > 0 else
                       f"sideways move {sideways + 1}/{c.sideways}: equal to the current on average" if move else
                       f"best survivor {diff:+.4g} against the current over {c.runs} seeds")
            self.log.emit({"event": "decision", "iteration": self.iteration, "accepted": move,
                           "improved": improved, "fsm": None if winner is None else winner.text,
                           "label": None if winner is None else winner.label,
                           "slot": None if winner is None else winner.slot,
                           "mean": None if winner is None else float(winner.scores.mean()),
                           "current_mean": float(scores.mean()), "budget_used": self.m.budget_used, "reason": why})
            for item in info:  # losers never become current: keep their scores, not their traces
                if not (move and item["fsm"] == winner.text):
                    self.store.prune(item["fsm"])
            idle = 0 if entries else idle + 1
            if idle >= IDLE_LIMIT:
                self.reason = f"no candidate to race in {IDLE_LIMIT} iterations"
                return
            if move:
                self.store.prune(emit_fsm(current, with_id=False))
                current, scores = winner.fsm, self._rebaseline(winner) if improved else winner.scores
                traces = self.m.traces(winner.text, self.seeds)
                self.accepted += improved
                sideways = 0 if improved else sideways + 1
                if scores.mean() > self.best[1].mean():
                    self._set_best(current, scores)
                self._record_current(current, scores)
            # On a plateau, race winners beat the current by luck and are accepted; their fresh-seed means
            # (the rebaseline) do not rise. Counting those as progress kept the search on a plateau for
            # most of its budget (benchmarks/search_efficiency.py, full scale), so "fresh" counts a climb
            # that the fresh seeds confirm.
            progress = improved and (c.progress == "accepted" or scores.mean() > climb_best)
            climb_best = max(climb_best, float(scores.mean())) if improved else climb_best
            stale = 0 if progress else stale + 1
            if c.patience and stale >= c.patience:
                if not c.restart:
                    self.reason = f"no progress in {c.patience} iterations"
                    return
                if self.m.budget_used + c.runs > c.loop_budget:
                    self.reason = "budget"
                    return
                self.store.prune(emit_fsm(current, with_id=False))
                current, scores = self._restart()
                self._record_current(current, scores)
                traces = self.m.traces(emit_fsm(current, with_id=False), self.seeds)
                stale = sideways = 0
                climb_best = float(scores.mean())

    def _set_best(self, fsm: FSM, scores: np.ndarray) -> None:
        """The FSM the search would return if it stopped now; a `best` event tells every reader of the log."""
        self.best = (fsm, scores)
        self.log.emit({"event": "best", "iteration": self.iteration, "fsm": emit_fsm(fsm, with_id=False),
                       "mean": float(scores.mean()), "budget_used": self.m.budget_used})

    def _record_current(self, fsm: FSM, scores: np.ndarray) -> None:
        """Keep every FSM that became the current, with its best mean as a current (for `_final`)."""
        text = emit_fsm(fsm, with_id=False)
        mean = float(scores.mean())
        if text not in self.currents or mean > self.currents[text][1]:
            self.currents[text] = (fsm, mean)

    def _final(self) -> None:
        """Measure the `--finalists` best currents and the start on 2 x --runs new seeds; keep the best there.

        The best of many currents' fresh-seed means is the luckiest of them: from elite 947 the
        search's best (by that mean) tested below the start in 4 of 5 searches of the second full
        benchmark. New seeds, the same for every finalist, choose among the few best again.
        """
        c = self.c
        if not c.finalists or len(self.currents) < 2:
            return
        start = emit_fsm(self.start[0], with_id=False)
        ranked = sorted(self.currents, key=lambda t: -self.currents[t][1])[:c.finalists]
        names = ranked + [start] * (start not in ranked)
        self.epoch += 2
        self.seeds = self._epoch_seeds(self.epoch - 1) + self._epoch_seeds(self.epoch)
        self.used_seeds |= set(self.seeds)
        entries = [_Entry(self.currents[t][0], t, "start" if t == start else f"finalist {i}", "finalist")
                   for i, t in enumerate(names)]
        self._measure(entries, len(self.seeds), "finalist")
        winner = max(entries, key=lambda e: e.scores.mean())  # first of equals: the best by its earlier mean
        self._set_best(winner.fsm, winner.scores)
        self.log.emit({"event": "finalists", "seeds": self.seeds, "fsms": names,
                       "earlier_means": [self.currents[t][1] for t in names],
                       "means": [float(e.scores.mean()) for e in entries], "fsm": winner.text,
                       "mean": float(winner.scores.mean()), "budget_used": self.m.budget_used})

    def _restart(self) -> tuple[FSM, np.ndarray]:
        """Race `--restart-designs` perturbations of the best FSM (3 random mutations each); go on from the winner.

        One perturbation is usually worse than the best: the race picks a good restart point
        for the price of a few first stages, as irace samples new designs around its elites.
        With `--diversify n`, restarts 1, 1 + n, ... race `--population` new random designs instead.
        """
        c = self.c
        self.restarts += 1
        if c.diversify and (self.restarts - 1) % c.diversify == 0:
            rng = np.random.default_rng([c.seed, self.iteration, 2])
            entries = self._designs(lambda: random_design(rng, c.max_states), c.population, 50, "random design",
                                    "restart")
        else:
            rng = np.random.default_rng([c.seed, self.iteration, 1])
            entries = self._designs(lambda: self._perturb(self.best[0], rng), c.restart_designs, 20,
                                    "perturbed best", "restart")
        if not entries:  # every design drawn already measured: restart from the best itself
            entries = [_Entry(self.best[0], emit_fsm(self.best[0], with_id=False), "best", "restart")]
        winner = self._race_designs(entries, "restart")
        self.log.emit({"event": "restart", "iteration": self.iteration, "size": len(entries),
                       "fsm": winner.text, "label": winner.label, "mean": float(winner.scores.mean()),
                       "budget_used": self.m.budget_used})
        return winner.fsm, self._rebaseline(winner) if len(entries) > 1 else winner.scores  # one: not selected

    def _perturb(self, fsm: FSM, rng: np.random.Generator, moves: int = 3) -> FSM:
        """A restart point: `moves` random mutations of the best FSM."""
        ctx = MutationContext(max_states=self.c.max_states)
        for _ in range(moves):
            found = neighbourhood(fsm, rng, 1, mix=self.c.mix, context=ctx)
            if found:
                fsm = found[0].fsm
        return fsm

    def _track_spearman(self) -> float | None:
        from estimators import spearman

        if len(self.track) < 3:
            return None
        predicted, measured = np.array(self.track).T
        rho = spearman(measured, predicted)
        return None if math.isnan(rho) else rho

    def _finish(self, reason: str) -> SearchResult:
        """Score the start and the best on the test seeds; log `end` (or `paused`, which a resume drops)."""
        c = self.c
        tests: dict[str, float | None] = {"start": None, "best": None}
        events = []
        if c.test_runs:
            seeds = fresh_seeds(c.test_runs)
            if set(seeds) & self.used_seeds:  # impossible unless 63-bit seeds collide; never report such a score
                raise PfsmError("a test seed equals a search seed; choose another --seed")
            for which, (fsm, _) in (("start", self.start), ("best", self.best)):
                text = emit_fsm(fsm, with_id=False)
                s = self.m.scores([(text, seeds)], test=True)[0]
                tests[which] = float(s.mean())
                events.append({"fsm": text, "which": which, "scores": s.tolist(), "mean": float(s.mean())})
        result = SearchResult(
            best_fsm=emit_fsm(self.best[0]), best_mean=float(self.best[1].mean()), best_test_mean=tests["best"],
            start_fsm=emit_fsm(self.start[0]), start_mean=float(self.start[1].mean()),
            start_test_mean=tests["start"], budget_used=self.m.budget_used, test_runs_used=self.m.test_used,
            replayed_runs=self.m.replayed,
            iterations=self.iteration, accepted=self.accepted, reason=reason, estimator=c.estimator,
            ranker_spearman=self._track_spearman(), ranker_candidates=len(self.track))
        if reason == "time limit":
            self.log.emit({"event": "paused", "tests": events, **dataclasses.asdict(result)})
        else:
            for e in events:
                self.log.emit({"event": "test", **e})
            self.log.emit({"event": "end", **dataclasses.asdict(result)})
        return result


def search(config: SearchConfig, out_dir: str | Path, *, executor: Executor | None = None,
           on_event: Callable[[dict], None] | None = None, time_limit: float | None = None) -> SearchResult:
    """Run (or resume, if `out_dir` holds a log of the same configuration) a local search.

    `time_limit` (seconds) stops the search between races with reason "time limit"; the start and
    the best so far are scored on the test seeds, and `search` on the same directory continues.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if (out / "events.jsonl").exists() and read_config(out) != config:
        raise PfsmError(f"{out}: holds a search with another configuration; use another --out or --resume it")
    log = EventLog(out / "events.jsonl", on_event)
    deadline = None if time_limit is None else time.monotonic() + time_limit
    state = _Search(config, out, log, executor, deadline)
    try:
        return state.run()  # a --time-limit pause comes back as a result (the start's race always finishes)
    finally:
        state.store.close()
        log.close()
