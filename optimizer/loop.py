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

import dataclasses
import math
import time
from collections.abc import Callable
from concurrent.futures import Executor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from optimizer.config import RANKERS, SearchConfig, fresh_seeds
from optimizer.event_log import LOG_VERSION, EventLog, chain, read_config
from optimizer.evidence import CLOSED, FLAT, INVISIBLE, VISIBLE, judge, predict_visible
from optimizer.executors import make_executor
from optimizer.measurer import Measurer
from optimizer.mutations import (
    MutationContext,
    neighbourhood,
    observation_counts,
    operator_of,
    random_design,
    transition_activity,
)
from optimizer.racing import paired_worse_p, race_stages
from optimizer.ranking import history_order, per_operator_order, ranked_in_turns, slot_counts
from optimizer.result import SearchResult
from optimizer.run_store import RunStore
from sim.errors import PfsmError
from sim.fsm import FSM, Variant, emit_fsm, parse_fsm, state_index_map
from sim.trace import Trace, TraceSet
from sim.version import SIMULATOR_VERSION

IDLE_LIMIT = 25  # iterations in a row with nothing to race (all duplicates or no-ops) before stopping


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
        self.m = Measurer(config, self.store, executor)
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
            ranker_spearman=self._track_spearman(), ranker_candidates=len(self.track), mission=c.mission)
        if reason == "time limit":
            self.log.emit({"event": "paused", "tests": events, **result.logged()})
        else:
            for e in events:
                self.log.emit({"event": "test", **e})
            self.log.emit({"event": "end", **result.logged()})
        return result


def search(config: SearchConfig, out_dir: str | Path | None = None, *, workers: int = 1, scheduler: str | None = None,
           executor: Executor | None = None, on_event: Callable[[dict], None] | None = None,
           rrd: str | Path | None = None, time_limit: float | None = None) -> SearchResult:
    """Run (or resume, if `out_dir` holds a log of the same configuration) a local search.

    Simulations run on `executor` if given, else on a Dask cluster (`scheduler`), else on `workers` local
    processes (1: in this process). `on_event` receives every event of the log as it happens (a dict with an
    "event" key: docs/search.md lists them). `rrd` writes the search's rerun recording to that file.
    `time_limit` (seconds) stops the search between races with reason "time limit"; the start and the best
    so far are scored on the test seeds, and `search` on the same directory continues. The default
    directory is runs/search-MISSION-SEED.
    """
    out = Path(out_dir) if out_dir is not None else config.default_out_dir
    if executor is not None:
        return _with_recording(config, out, executor, on_event, rrd, time_limit)
    with make_executor(workers, scheduler) as own:
        return _with_recording(config, out, own, on_event, rrd, time_limit)


def _with_recording(config: SearchConfig, out: Path, executor: Executor | None,
                    on_event: Callable[[dict], None] | None, rrd: str | Path | None,
                    time_limit: float | None) -> SearchResult:
    """The search, with viz's recorder listening too when `rrd` is given (rerun is imported only then)."""
    if rrd is None:
        return _run(config, out, executor, on_event, time_limit)
    from viz import SearchRecorder
    from viz.sinks import close_recording, open_recording

    rec = open_recording(Path(rrd), name=f"pfsm search {config.mission} seed {config.seed}",
                         application_id="pfsm_search")
    try:
        result = _run(config, out, executor, chain(SearchRecorder(rec, strict=False), on_event), time_limit)
    finally:
        close_recording(rec)
    return dataclasses.replace(result, recording=str(rrd))


def _run(config: SearchConfig, out: Path, executor: Executor | None, on_event: Callable[[dict], None] | None,
         time_limit: float | None) -> SearchResult:
    out.mkdir(parents=True, exist_ok=True)
    if (out / "events.jsonl").exists() and read_config(out) != config:
        raise PfsmError(f"{out}: holds a search with another configuration; use another --out or --resume it")
    log = EventLog(out / "events.jsonl", on_event)
    deadline = None if time_limit is None else time.monotonic() + time_limit
    state = _Search(config, out, log, executor, deadline)
    try:
        result = state.run()  # a --time-limit pause comes back as a result (the start's race always finishes)
    finally:
        state.store.close()
        log.close()
    return dataclasses.replace(result, out_dir=str(out))
