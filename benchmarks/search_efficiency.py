"""Does the design loop design? Best-so-far *test* score against simulation runs spent, per search arm.

Every search is a run directory under --runs-dir (default benchmarks/runs/search_efficiency) that
`optimizer.search` resumes: a killed benchmark continues where it stopped and never
recomputes a completed run. Searches are run seed by seed across the arms, so a partial benchmark
covers every arm. The score that selected an FSM is biased (winner's curse), so every curve is
the search's own best-so-far FSM at each checkpoint (what it would return if stopped there,
replayed from its log by `search_trajectory`), measured on the 30 fresh test seeds of
`optimizer.fresh_seeds` (the same for every arm and disjoint from every search seed);
test runs are cached in --runs-dir/test_scores.jsonl. Each finished search's trajectory and test
curve also go to the committed benchmarks/results/search_efficiency_<scale>_searches.jsonl
(`SearchRecords`), from which the tables and figures are built: the run directories are ignored by
git, and a fresh checkout, which lacks them, still rebuilds every row.

Arms (--scale full: 2500 steps, 20 robots, --runs 10):
    foraging-random:  from random starts, 5 search seeds, budget 2000: default, random, irace
    foraging-elite:   from elite 947, 5 seeds, budget 1000: default, random, dwis (plain top-k by
                      the point estimate, no invisible share), all, strict (accept only
                      race winners a one-sided paired t-test backs at 0.05), finalists (--finalists 2),
                      copies (--drop-copies), diverse and random-diverse (--diversify 2; also in
                      foraging-random)
    every scenario:   structural and random-structural (--mix structural: add_state and
                      change_behaviour drawn 3x as often), ranker-dawis (--estimator dawis), visible1
                      (--invisible-slots 5: one visible slot of the 6), invisible-dr
                      (--invisible-ranker dr), param-twins and random-param-twins
                      (--replay-params: a parameter change the runs could not tell is read off
                      the current's traces), cued and random-cued (--mix cued: new states entered on
                      an occasional cue of their source, optimizer.mutations.add_cued_state),
                      cued-all (--mix cued-all: both add_state and add_cued_state), cued-pi,
                      cued-open, cued-spread and cued-turns (rankings of the visible slots, the
                      eighth to tenth runs), cued-ops (--invisible-ranker per-operator: the invisible
                      share given to the operators in turn),
                      turns-swap (cued-turns with --mix cued-swap: a new state may also be entered
                      from a state full of transitions), turns-replace (cued-turns with --mix
                      cued-replace: at the state cap, a state makes way for a cued one), turns-history
                      (cued-turns with --invisible-ranker history: the invisible share by its
                      operators' record in the search) and turns-dawis (cued-turns ranked by dawis;
                      both defined after the twelfth run, not yet run)
    aggregation, shelter: from random starts, 3 seeds, budget 1000: default, random, irace
Arms (--scale chocolate: 1200 steps, 20 robots, --runs 10): aac, cfa, lcn and spc from random starts, 10
    search seeds, budget 2000: default, random, irace, optuna (Optuna's TPE, benchmarks/optuna_tpe/)
    cued-open and cued-pi (the eighth run: --rank-by p-improve, cued-open also --share-pool open); cued-spread
    and cued-turns (the ninth run: --rank-by spread, and p-improve+spread; the tenth ran cued-turns in every
    scenario, and aggregation and shelter with `--seeds 10 --arms random-cued cued-pi cued-turns`)
    Every arm but the cued ones draws the mix `all`, the search's default before the seventh run
    (PREVIOUS_MIX), and every arm that names no --rank-by ranks by the point delta, the default
    before the eighth; `cued-pi` was the search's default from the eighth run, `cued-turns` is since the
    eleventh (which ran cued-ops, turns-swap and turns-replace from elite 947, cued-turns at 10 seeds
    there, and foraging from random starts with `--seeds 10 --arms cued-turns cued-pi random-cued`).
    <arm>-v2: the same arm without coupled replay (see V2_LOOP), the second full run
    <arm>-v1: the same arm with the loop of the first full run (see V1_LOOP; kept in the
              run directories and in ranker_in_search.py, no longer in these tables)
irace is Debian's r-cran-irace 3.5 over the Chocolate grammar with pfsm as its target runner
(benchmarks/irace/); its best-so-far is its elite after each iteration. irace refuses a budget
below 1008 for this grammar, so its 1000-run arms get 1008 (its curve is read at the same
checkpoints).

    .venv/bin/python benchmarks/search_efficiency.py --scale small    # a few minutes: the machinery
    .venv/bin/python benchmarks/search_efficiency.py --scale full     # many hours: run it again to continue
    .venv/bin/python benchmarks/search_efficiency.py --scale full --report-only   # tables and figures so far
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from optimizer import SearchConfig, fresh_seeds, search
from sim import SimJob, run_job
from sim.missions import get_mission
from sim.version import SIMULATOR_VERSION

HERE = Path(__file__).parent
ELITE_947 = ("--nstates 3 --s0 0 --rwm0 15 --n0 4 --n0x0 1 --c0x0 4 --p0x0 9 --w0x0 3.03 --n0x1 1 --c0x1 3 --p0x1 1 "
             "--w0x1 3.88 --n0x2 1 --c0x2 5 --p0x2 0.65 --n0x3 1 --c0x3 2 --p0x3 0.13 --s1 1 --n1 1 --n1x0 1 "
             "--c1x0 4 --p1x0 6 --w1x0 2.09 --s2 0 --rwm2 53 --n2 4 --n2x0 0 --c2x0 0 --p2x0 0.35 --n2x1 0 "
             "--c2x1 1 --p2x1 0.82 --n2x2 1 --c2x2 3 --p2x2 6 --w2x2 5.73 --n2x3 0 --c2x3 2 --p2x3 0.42")
IRACE_MIN_BUDGET = 1008  # irace 3.5 refuses less for this grammar (101 parameters, 8 planned iterations)
# Every arm of the runs before the seventh draws the mix the search had by default then ("all"): pinned, so
# that their run directories still resume and each arm still changes one thing against `default`. The
# search's default since the seventh run is the arm `cued` (its random order: `random-cued`).
PREVIOUS_MIX = {"mix": "all"}
RANKER_OPTIONS: dict[str, dict[str, Any]] = {  # arm name -> SearchConfig options
    "default": {},
    "dwis": {"estimator": "dwis", "rank_by": "estimate", "invisible_slots": 0},
    # the share of invisible slots means nothing to these rankers: pinned to the first loop's value, so that
    # their run directories of before the default changed (to 4) still resume
    "random": {"estimator": "random", "invisible_slots": 3},
    "all": {"estimator": "all", "invisible_slots": 3},
    "strict": {"accept_alpha": 0.05},  # the default, counting only race winners a paired t-test backs
    "finalists": {"finalists": 2},  # the default, choosing its best among 2 + the start on 20 new seeds
    "copies": {"drop_copies": True},  # the default, dropping a candidate whose runs are the current's, bit for bit
    "diverse": {"diversify": 2},  # the default, restarting from new random designs every other restart (first)
    "random-diverse": {"estimator": "random", "invisible_slots": 3, "diversify": 2},
    "ranker-dawis": {"estimator": "dawis"},  # the default, with the discounting-aware D_WIS ranking its visible slots
    "invisible-dr": {"invisible_ranker": "dr"},  # the default, its invisible share ranked by doubly robust IS
    "visible1": {"invisible_slots": 5},  # the default, with one visible slot of the 6 instead of 2
    "structural": {"mix": "structural"},  # the default, drawing add_state and change_behaviour 3x as often
    "random-structural": {"estimator": "random", "invisible_slots": 3, "mix": "structural"},
    "param-twins": {"replay_params": True},  # the default, reading off parameter changes the runs cannot tell
    "random-param-twins": {"estimator": "random", "invisible_slots": 3, "replay_params": True},
    "cued": {"mix": "cued"},  # the default, new states entered on an occasional cue of their source (seventh run)
    "random-cued": {"estimator": "random", "invisible_slots": 3, "mix": "cued"},
    "cued-all": {"mix": "cued-all"},  # the default, drawing both add_state and add_cued_state
    # cued, with its 2 ranked slots by probability of improvement and its 4 others at random over every open
    # candidate (visible ones included): benchmarks/analyses/ranking_probe.py (the eighth run)
    "cued-open": {"mix": "cued", "rank_by": "p-improve", "share_pool": "open"},
    "cued-pi": {"mix": "cued", "rank_by": "p-improve"},  # cued, its 2 ranked slots by probability of improvement
    "cued-spread": {"mix": "cued", "rank_by": "spread"},  # (the ninth run) ... by the width of delta's interval
    "cued-turns": {"mix": "cued", "rank_by": "p-improve+spread"},  # ... the first by p_improve, the second by spread
    # cued-pi, its invisible share given to the operators in turn (the eleventh run): drawn uniformly, the share went
    # mostly to behaviour-parameter changes (40 % of the default's runs from elite 947) and seldom to new states
    "cued-ops": {"mix": "cued", "rank_by": "p-improve", "invisible_ranker": "per-operator"},
    # cued-turns, its new states also entered from a source full of transitions, in place of its least-fired one
    "turns-swap": {"mix": "cued-swap", "rank_by": "p-improve+spread"},
    # cued-turns, with a move that frees a place for a cued state at the state cap (remove one, add one)
    "turns-replace": {"mix": "cued-replace", "rank_by": "p-improve+spread"},
    # cued-turns, its invisible share ranked by the operators' mean gain on the search's races so far (the local-search
    # reports' operator rankings, in a search: benchmarks/analyses/p_k_replicates.py)
    "turns-history": {"mix": "cued", "rank_by": "p-improve+spread", "invisible_ranker": "history"},
    # cued-turns ranked by dawis: over 30 shelter neighbourhoods its top 3 beat dwis's by 45 points of the way from
    # random to perfect [13, 126], and it predicts 7 % of clearly harmful changes as gains there, dwis 22 %
    # (benchmarks/results/p_k_replicates_shelter.txt); ranker-dawis ran with the older default
    "turns-dawis": {"mix": "cued", "rank_by": "p-improve+spread", "estimator": "dawis"},
}
RANKER_OPTIONS = {arm: {**PREVIOUS_MIX, **options} for arm, options in RANKER_OPTIONS.items()}
# The loop of the first full run (up to commit bd1344d): visible candidates ranked by expected
# gain, any accepted improvement reset --patience, restarts from one perturbation. Its arms are kept as
# "<arm>-v1" (their run directories and results).
V1_LOOP = {"rank_by": "ei", "progress": "accepted", "restart_designs": 1, "replay": False}
# The loop of the second full run (up to commit 2e6ea6e): every candidate's runs simulated, none read off
# the current's traces (optimizer.loop's `replay`).
V2_LOOP = {"replay": False}
RANKER_OPTIONS |= ({f"{arm}-v1": {**V1_LOOP, **options} for arm, options in RANKER_OPTIONS.items()}
                   | {f"{arm}-v2": {**V2_LOOP, **options} for arm, options in RANKER_OPTIONS.items()})
# Every arm that names no ranking key ranked by the point delta, the search's default before the eighth run (its
# default since was `cued-pi`, the cued mix with --rank-by p-improve, and is `cued-turns` since the eleventh)
RANKER_OPTIONS = {arm: {"rank_by": "estimate", **options} for arm, options in RANKER_OPTIONS.items()}


@dataclass(frozen=True)
class Scenario:
    name: str
    mission: str
    budget: int
    seeds: int
    arms: tuple[str, ...]
    initial: str | None = None


@dataclass(frozen=True)
class Scale:
    steps: int
    robots: int
    runs: int
    test_runs: int
    scenarios: tuple[Scenario, ...]
    options: dict[str, Any] = field(default_factory=dict)


FIFTH_RUN_ARMS = ("structural", "random-structural", "ranker-dawis", "visible1", "invisible-dr",  # every scenario
                  "param-twins", "random-param-twins",  # (the param-twins arms: the sixth run)
                  "cued", "random-cued", "cued-all",  # (the seventh run)
                  "cued-open", "cued-pi",  # (the eighth run)
                  "cued-spread", "cued-turns",  # (the ninth run)
                  "cued-ops", "turns-swap", "turns-replace",  # (the eleventh run)
                  "turns-history", "turns-dawis")  # (defined after the twelfth: issue 10's p_3 analysis)
SCALES = {
    "full": Scale(2500, 20, 10, 30, (
        Scenario("foraging-random", "foraging", 2000, 5, ("default", "random", "irace", "diverse", "random-diverse",
                                                           *FIFTH_RUN_ARMS, "default-v2", "random-v2")),
        Scenario("foraging-elite", "foraging", 1000, 5, ("default", "random", "dwis", "all", "strict", "finalists",
                                                         "copies", "diverse", "random-diverse", *FIFTH_RUN_ARMS,
                                                         "default-v2", "random-v2", "dwis-v2", "all-v2"),
                 ELITE_947),
        Scenario("aggregation-random", "aggregation", 1000, 3, ("default", "random", "irace", *FIFTH_RUN_ARMS,
                                                                "default-v2", "random-v2")),
        Scenario("shelter-random", "shelter", 1000, 3, ("default", "random", "irace", *FIFTH_RUN_ARMS,
                                                        "default-v2", "random-v2")),
    )),
    # the Chocolate benchmark's four new missions at the study's 120 s, from random starts (issue 40); the arms
    # are the search's default, the random order of the same loop, and irace
    "chocolate": Scale(1200, 20, 10, 30, tuple(
        Scenario(f"{mission}-random", mission, 2000, 10, ("default", "random", "irace", "optuna"))
        for mission in ("aac", "cfa", "lcn", "spc"))),
    "small": Scale(400, 20, 4, 10, (
        Scenario("foraging-random", "foraging", 120, 2, ("default", "random")),
        Scenario("foraging-elite", "foraging", 80, 2, ("default", "dwis", "random", "all"), ELITE_947),
    ), {"neighbours": 12, "population": 6}),
}


class TestScores:
    """Scores on the fresh test seeds, cached in one append-only file (a killed benchmark loses none)."""

    def __init__(self, path: Path, scale: Scale) -> None:
        self.path, self.scale = path, scale
        self.seeds = fresh_seeds(scale.test_runs)
        self.cache: dict[tuple[str, str, int], float] = {}
        if path.exists():
            for line in path.read_text().splitlines():
                try:
                    r = json.loads(line)
                except json.JSONDecodeError:
                    continue
                if r.get("simulator", 1) == SIMULATOR_VERSION:  # another version's runs differ: simulated again
                    self.cache[(r["mission"], r["fsm"], r["seed"])] = r["score"]

    def mean(self, mission: str, fsm: str, pool: ProcessPoolExecutor) -> float:
        s = self.scale
        missing = [seed for seed in self.seeds if (mission, fsm, seed) not in self.cache]
        jobs = [SimJob(fsm, mission, seed, s.steps, s.robots) for seed in missing]
        with open(self.path, "a") as fh:
            for seed, trace in zip(missing, pool.map(run_job, jobs), strict=True):
                self.cache[(mission, fsm, seed)] = trace.score
                fh.write(json.dumps({"mission": mission, "fsm": fsm, "seed": seed, "score": trace.score,
                                     "simulator": SIMULATOR_VERSION}) + "\n")
                fh.flush()
        return float(np.mean([self.cache[(mission, fsm, seed)] for seed in self.seeds]))


class SearchRecords:
    """Each finished search's best-so-far trajectory and test curve, in a committed file.

    The run directories are ignored by git, so a fresh checkout lacks them: the tables and figures
    are built from these records, and a search whose directory is gone keeps its row. A record is
    rewritten (the last line of a key wins) whenever its search is read from its run directory.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.records: dict[tuple[str, str, int], dict[str, Any]] = {}
        if path.exists():
            for line in path.read_text().splitlines():
                r = json.loads(line)
                self.records[(r["scenario"], r["arm"], r["seed"])] = r

    def get(self, scenario: str, arm: str, seed: int) -> dict[str, Any] | None:
        return self.records.get((scenario, arm, seed))

    def seeds(self, scenario: str, arm: str) -> int:
        """One past the highest seed recorded for the arm (0 if none)."""
        return max((seed + 1 for sc, a, seed in self.records if (sc, a) == (scenario, arm)), default=0)

    def put(self, scenario: str, arm: str, seed: int, trajectory: list[tuple[int, str]], points: list[int],
            scores: list[float | None], wall_s: float | None = None, resumed: bool = False) -> None:
        """`wall_s`: the wall time of the invocation that finished the search (None: keep the recorded one);
        `resumed`: that invocation resumed it after a kill, so the time before the kill is missing."""
        old = self.get(scenario, arm, seed) or {}
        record = {"scenario": scenario, "arm": arm, "seed": seed, "checkpoints": points, "test_curve": scores,
                  "trajectory": [list(p) for p in trajectory],
                  "wall_s": old.get("wall_s") if wall_s is None else round(wall_s)}
        if (old.get("wall_resumed", False) if wall_s is None else resumed):
            record["wall_resumed"] = True  # only when set: the records written before the flag stay as they are
        if record != old:
            self.records[(scenario, arm, seed)] = record
            self.path.parent.mkdir(exist_ok=True)
            with open(self.path, "a") as fh:
                fh.write(json.dumps(record) + "\n")


def search_trajectory(out: Path) -> list[tuple[int, str]]:
    """(runs spent, best-so-far FSM) at every change of the search's own best, replayed from its log.

    As `optimizer.loop` keeps it: the start (the initial FSM, or the population winner measured
    again on fresh seeds), then every new current whose mean beats the best: an improvement by its
    mean on the fresh seeds of the next epoch (its `baseline`, when the budget allowed one), a
    sideways move by its race mean. Restart points never become the best on their own. The change
    counts at the runs spent when the search knew it (after the baseline). The final point is the
    FSM the search returns (checked by tests/test_search_efficiency.py).
    """
    lines = (out / "events.jsonl").read_text().splitlines()
    logged = [json.loads(line) for line in lines if '"event": "best"' in line]
    if logged:  # the search logs its own best (`best` events); older logs are replayed below
        points = [(e["budget_used"], e["fsm"]) for e in logged if e["event"] == "best"]
        # the finalists' choice is logged again when it is the best already: not a change
        return [p for k, p in enumerate(points) if k == 0 or p[1] != points[k - 1][1]]
    best, points = -np.inf, []
    pending: tuple[str, float] | None = None  # an improvement (or the population winner) awaiting its baseline

    def offer(fsm: str, mean: float, used: int) -> None:
        nonlocal best
        if mean > best:
            best = mean
            points.append((used, fsm))

    for line in lines:
        e = json.loads(line)
        kind = e["event"]
        if kind == "baseline" and pending is not None:
            offer(pending[0], e["mean"], e["budget_used"])
            pending = None
            continue
        if pending is not None and kind != "measure":  # no baseline came: the budget was spent
            offer(*pending, e.get("budget_used", points[-1][0] if points else 0))
            pending = None
        if kind == "end":
            break
        if kind == "finalists":  # the finalists' new seeds choose the best, even below the earlier best mean
            best = e["mean"]
            if not points or points[-1][1] != e["fsm"]:
                points.append((e["budget_used"], e["fsm"]))
            continue
        if kind == "measure" and e["role"] == "initial":
            offer(e["fsm"], e["mean"], e["budget_used"])
        elif kind == "population" or (kind == "decision" and e["accepted"] and e["improved"]):
            pending = (e["fsm"], e["mean"])
        elif kind == "decision" and e["accepted"]:  # sideways: its race scores become the current's
            offer(e["fsm"], e["mean"], e["budget_used"])
    return points


def records_path(scale_name: str) -> Path:
    return HERE / "results" / f"search_efficiency_{scale_name}_searches.jsonl"


def checkpoints(budget: int) -> list[int]:
    return [round(budget * f) for f in (0.125, 0.25, 0.375, 0.5, 0.625, 0.75, 0.875, 1.0)]


def run_arm(scenario: Scenario, arm: str, seed: int, scale: Scale, runs_dir: Path,
            pool: ProcessPoolExecutor) -> tuple[Path, float | None, bool]:
    """Run (or resume, or skip if finished) one search; returns its run directory, the wall time spent now
    (None: it was finished before) and whether it was resumed."""
    out = runs_dir / scenario.name / arm / f"seed-{seed}"
    if finished(arm, out):
        return out, None, False
    resumed = out.exists()
    if resumed:
        print(f"{scenario.name} {arm} seed {seed}: resuming ({out})", flush=True)
    started = time.perf_counter()
    if arm == "irace":
        from benchmarks.irace.run_irace import run_irace

        budget = max(scenario.budget, IRACE_MIN_BUDGET)
        run_irace(scenario.mission, budget, seed + 1, out, steps=scale.steps, robots=scale.robots)
    elif arm == "optuna":
        from benchmarks.optuna_tpe.run_tpe import run_tpe

        run_tpe(scenario.mission, scenario.budget, seed + 1, out, steps=scale.steps, robots=scale.robots,
                executor=pool)
    else:
        config = SearchConfig(mission=scenario.mission, budget=scenario.budget, runs=scale.runs, seed=seed,
                              steps=scale.steps, robots=scale.robots, initial=scenario.initial, test_runs=0,
                              **{**scale.options, **RANKER_OPTIONS[arm]})
        search(config, out, executor=pool)
    return out, time.perf_counter() - started, resumed


def searched(arm_dir: Path) -> int:
    """One past the highest seed with a run directory under `arm_dir` (0 if none)."""
    found = [int(d.name.removeprefix("seed-")) for d in arm_dir.glob("seed-*") if d.name[5:].isdigit()]
    return max(found, default=-1) + 1


def trajectory_of(arm: str, out: Path) -> list[tuple[int, str]]:
    if arm == "irace":
        from benchmarks.irace.run_irace import trajectory

        return trajectory(out)
    if arm == "optuna":
        from benchmarks.optuna_tpe.run_tpe import trajectory as tpe_trajectory

        return tpe_trajectory(out)
    return search_trajectory(out)


def finished(arm: str, out: Path) -> bool:
    if arm in ("irace", "optuna"):
        return (out / "result.json").exists()
    return (out / "events.jsonl").exists() and '"event": "end"' in (out / "events.jsonl").read_text()


def best_so_far(traj: list[tuple[int, str]], points: list[int]) -> list[str | None]:
    """The search's best FSM at each checkpoint (None before the first FSM)."""
    out = []
    for budget in points:
        seen = [fsm for used, fsm in traj if used <= budget]
        out.append(seen[-1] if seen else None)
    return out


def curve(traj: list[tuple[int, str]], points: list[int], mission: str, tests: TestScores,
          pool: ProcessPoolExecutor) -> list[float | None]:
    """Test score of the best-so-far FSM at each checkpoint (None before the first FSM)."""
    return [None if fsm is None else tests.mean(mission, fsm, pool) for fsm in best_so_far(traj, points)]


def report(scale_name: str, scale: Scale, runs_dir: Path, pool: ProcessPoolExecutor, wall: dict[str, float],
           command: str) -> str:
    tests = TestScores(runs_dir / "test_scores.jsonl", scale)
    records = SearchRecords(records_path(scale_name))
    lines = [f"# search_efficiency.py --scale {scale_name}: best-so-far TEST score (mean over {scale.test_runs} "
             f"fresh seeds) against runs spent",
             f"# {time.strftime('%Y-%m-%d')}, python {platform.python_version()}, {platform.machine()}; "
             f"{scale.steps} steps, {scale.robots} robots, --runs {scale.runs}; command: {command}",
             "# median over search seeds [min, max]; with n seeds the range covers the median with probability "
             "1 - 2^(1-n) (94% at 5, 75% at 3); runs spent: search runs only (test runs are extra)"]
    figure: dict[str, dict[str, tuple[list[int], np.ndarray]]] = {}
    seeds_of: dict[str, dict[str, list[int]]] = {}  # the search seed of each row of figure's curves
    for sc in scale.scenarios:
        points = checkpoints(sc.budget)
        minimised = get_mission(sc.mission).minimise
        lines.append(f"\n## {sc.name} ({sc.mission}, budget {sc.budget}, start: "
                     f"{'elite 947' if sc.initial else 'random'})"
                     + (" (scores as ARGoS prints them, lower is better; the figure and the comparisons below "
                        "show pfsm's objective, -score)" if minimised else ""))
        lines.append(f"{'arm':10s} {'done':>5s}  checkpoints (runs): " + " ".join(str(p) for p in points))
        figure[sc.name] = {}
        for arm in sc.arms:
            rows, planned = [], max(sc.seeds, records.seeds(sc.name, arm), searched(runs_dir / sc.name / arm))
            for seed in range(planned):
                out = runs_dir / sc.name / arm / f"seed-{seed}"
                if finished(arm, out):
                    traj = trajectory_of(arm, out)
                    records.put(sc.name, arm, seed, traj, points, curve(traj, points, sc.mission, tests, pool))
                found = records.get(sc.name, arm, seed)
                if found is not None and found["checkpoints"] == points:
                    rows.append(found["test_curve"])
                    seeds_of.setdefault(sc.name, {}).setdefault(arm, []).append(seed)
            if not rows:
                lines.append(f"{arm:10s} {0:>2d}/{planned:<2d} (not run yet)")
                continue
            curves = np.array([[np.nan if v is None else v for v in row] for row in rows], dtype=float)
            shown = -curves if minimised else curves
            med = np.nanmedian(shown, axis=0)
            lo, hi = np.nanmin(shown, axis=0), np.nanmax(shown, axis=0)
            digits = 3 if np.nanmax(np.abs(curves)) < 10 else 1  # aggregation scores are fractions
            cells = " ".join(f"{m:.{digits}f} [{a:.{digits}f}, {b:.{digits}f}]" for m, a, b in zip(med, lo, hi,
                                                                                          strict=True))
            lines.append(f"{arm:10s} {len(rows):>2d}/{planned:<2d} {cells}")
            figure[sc.name][arm] = (points, curves)
    lines += targets(figure, seeds_of)
    if wall:
        lines.append("\n# wall time of the searches run by this invocation (s): "
                     + ", ".join(f"{k} {v:.0f}" for k, v in wall.items()))
    lines += wall_times(records, scale)
    _plot(figure, HERE / "results" / f"search_efficiency_{scale_name}.png")
    return "\n".join(lines) + "\n"


def wall_times(records: SearchRecords, scale: Scale) -> list[str]:
    """Wall time of each recorded search of the scale's scenarios and arms, from the committed records (so a
    report rebuilt on a fresh checkout keeps them); >= marks a search resumed after a kill."""
    arms = {(sc.name, arm) for sc in scale.scenarios for arm in sc.arms}
    out = ["\n# wall time per search (s), from the records' wall_s (2 workers on 2 cores; other work shared the "
           "cores during part of the runs); >= marks a search resumed after a kill (its time before the kill is "
           "not counted)"]
    out += [f"#   {sc} {arm} seed {seed}: {'>=' if r.get('wall_resumed') else ''}{r['wall_s']}"
            for (sc, arm, seed), r in records.records.items() if (sc, arm) in arms and r.get("wall_s") is not None]
    return out


def targets(figure: dict[str, dict[str, tuple[list[int], np.ndarray]]],
            seeds_of: dict[str, dict[str, list[int]]]) -> list[str]:
    """The issue's targets, read off the medians; 'separate' only where the [min, max] bands do not overlap.
    "No worse than random" is also tested seed by seed (`paired_worse`): two arms' searches of one seed start
    from the same designs."""
    out = ["\n## targets (medians over the seeds run so far; n = seeds per arm)"]

    def final(scenario: str, arm: str) -> tuple[float, float, float, int] | None:
        if arm not in figure.get(scenario, {}):
            return None
        c = figure[scenario][arm][1][:, -1]
        return float(np.nanmedian(c)), float(np.nanmin(c)), float(np.nanmax(c)), len(c)

    def first_reaching(scenario: str, arm: str, level: float) -> int | None:
        points, curves = figure[scenario][arm]
        med = np.nanmedian(curves, axis=0)
        return next((p for p, m in zip(points, med, strict=True) if m >= level), None)

    # (the search's default, the random orders it must not fall below, the `all` arm): the ninth run's arm, the
    # eighth run's two candidates, the cued mix (the default since the seventh run), the mix of the runs before
    # it, and the second full run's loop
    for default, randoms, all_ in (("turns-replace", ("random-cued", "random"), "all"),
                                   ("turns-swap", ("random-cued", "random"), "all"),
                                   ("cued-ops", ("random-cued", "random"), "all"),
                                   ("cued-turns", ("random-cued", "random"), "all"),
                                   ("cued-spread", ("random-cued", "random"), "all"),
                                   ("cued-pi", ("random-cued", "random"), "all"),
                                   ("cued-open", ("random-cued", "random"), "all"),
                                   ("cued", ("random-cued", "random"), "all"), ("default", ("random",), "all"),
                                   ("default-v2", ("random-v2",), "all-v2")):
        fr = "foraging-random"
        d, i = final(fr, default), final(fr, "irace")
        if d and i:
            reach = first_reaching(fr, default, i[0])
            out.append(f"- {fr}: {default} {d[0]:.1f} (n={d[3]}) vs irace {i[0]:.1f} (n={i[3]}) at the end: "
                       f"{'met' if d[0] >= i[0] else 'missed'}; {_bands(d, i)}; "
                       f"{default} reaches irace's final median at {reach if reach else 'no checkpoint'} "
                       f"({'met' if reach and reach <= 1000 else 'missed'}: at most 1000)")
        out += _shifts_over_irace(figure, default)
        fe = "foraging-elite"
        d = final(fe, default)
        if d:
            out.append(f"- {fe}: {default} {d[0]:.1f} (n={d[3]}) after 1000 runs: "
                       f"{'met' if d[0] >= 43 else 'missed'} (at least 43)")
            a = final(fe, all_)
            if a:
                reach = first_reaching(fe, default, a[0])
                out.append(f"- {fe}: {default} reaches `{all_}`'s final median {a[0]:.1f} at "
                           f"{reach if reach else 'no checkpoint'} "
                           f"({'met' if reach and reach <= 1000 / 3 else 'missed'}: at most 1/3 of its 1000)")
        for scenario, arms in figure.items():
            for random_ in randoms:
                if default in arms and random_ in arms:
                    dm = np.nanmedian(arms[default][1], axis=0)
                    rm = np.nanmedian(arms[random_][1], axis=0)
                    worse = [p for p, a, b in zip(arms[default][0], dm, rm, strict=True) if a < b]
                    out.append(f"- {scenario}: {default} no worse than {random_} at every checkpoint: "
                               f"{'met' if not worse else 'missed at ' + ', '.join(map(str, worse))}; "
                               + paired_worse(arms[default], arms[random_], seeds_of[scenario][default],
                                              seeds_of[scenario][random_]))
    for random_ in ("random-cued", "random"):  # is the gain over irace the loop's, whatever its order?
        out += _shifts_over_irace(figure, random_)
    for arm in ("default", "random"):  # the second peer
        out += _shifts_over_irace(figure, arm, "optuna")
    for challenger in CHALLENGERS:  # a candidate default, paired seed by seed with the default in both directions
        for scenario, arms in figure.items():
            if challenger in arms and DEFAULT_ARM in arms:
                a, b = arms[challenger], arms[DEFAULT_ARM]
                sa, sb = seeds_of[scenario][challenger], seeds_of[scenario][DEFAULT_ARM]
                diff = paired_differences(a, b, sa, sb)[:, -1]
                digits = 3 if np.nanmax(np.abs(b[1])) < 10 else 1
                out.append(f"- {scenario}: {challenger} less {DEFAULT_ARM} at the end, median over common seeds "
                           f"{np.nanmedian(diff):+.{digits}f} [{np.nanmin(diff):+.{digits}f}, "
                           f"{np.nanmax(diff):+.{digits}f}]; {challenger} against {DEFAULT_ARM}, "
                           f"{paired_worse(a, b, sa, sb)}; {DEFAULT_ARM} against {challenger}, "
                           f"{paired_worse(b, a, sb, sa)}")
    return out


DEFAULT_ARM = "cued-turns"  # the search's defaults since the eleventh run
CHALLENGERS = ("turns-history", "turns-dawis")  # issue 10's candidates: the invisible share by the operators'
#                                                  record (p_3's dwis+op), and the ranker dawis


def _shifts_over_irace(figure: dict[str, dict[str, tuple[list[int], np.ndarray]]], arm: str,
                       peer: str = "irace") -> list[str]:
    """`_shift` of `arm` over a peer (irace, optuna) at the middle and the end of each random-start scenario: the
    peers share no seeds with the loop, so the interval is unpaired. Minimised missions: on pfsm's objective."""
    out = []
    for scenario, arms in figure.items():
        if arm in arms and peer in arms and scenario.endswith("-random"):
            points = arms[arm][0]
            out.append(f"- {scenario}: {arm} " + _shift(arms[arm], arms[peer], peer,
                                                        [points[len(points) // 2 - 1], points[-1]]))
    return out


def paired_differences(a: tuple[list[int], np.ndarray], b: tuple[list[int], np.ndarray], seeds_a: list[int],
                       seeds_b: list[int]) -> np.ndarray:
    """a's curve less b's, one row per search seed both arms ran (in seed order), one column per checkpoint."""
    common = sorted(set(seeds_a) & set(seeds_b))
    return a[1][[seeds_a.index(s) for s in common]] - b[1][[seeds_b.index(s) for s in common]]


def paired_worse(a: tuple[list[int], np.ndarray], b: tuple[list[int], np.ndarray], seeds_a: list[int],
                 seeds_b: list[int], alpha: float = 0.05) -> str:
    """Arm a against arm b over the search seeds both ran: at the last checkpoint, on how many seeds a is below b
    and the one-sided Wilcoxon signed-rank p-value of "a is worse"; then the checkpoints where that p is below
    `alpha` (none: a is not shown worse). Exact p-values; from 6 common seeds on one can fall below 5%."""
    from scipy.stats import wilcoxon

    diff = paired_differences(a, b, seeds_a, seeds_b)
    if len(diff) < 3:
        return f"paired: {len(diff)} common seeds, too few"

    def p_worse(d: np.ndarray) -> float:
        d = d[~np.isnan(d)]
        return 1.0 if not np.any(d) else float(wilcoxon(d, alternative="less", zero_method="zsplit").pvalue)

    ps = [p_worse(diff[:, j]) for j in range(diff.shape[1])]
    worse = [str(p) for p, q in zip(a[0], ps, strict=True) if q < alpha]
    return (f"paired over {len(diff)} seeds: below on {int(np.sum(diff[:, -1] < 0))} at the end "
            f"(one-sided Wilcoxon p = {ps[-1]:.2f}); worse at 5% at "
            f"{', '.join(worse) if worse else 'no checkpoint'}")


def mann_whitney_critical(n: int, m: int, level: float = 0.95) -> int | None:
    """The largest u with P(U <= u) <= (1 - level) / 2 under the null, U the Mann-Whitney count of two samples of
    sizes n and m (exact: the number of orderings with each count, by the usual recurrence); None if even
    U = 0 is likelier than that (too few searches for an interval at this level)."""
    counts: dict[tuple[int, int], list[int]] = {}  # (n, m) -> number of orderings with U = 0, 1, ..., n m

    def table(a: int, b: int) -> list[int]:
        if (a, b) not in counts:
            if a == 0 or b == 0:
                counts[(a, b)] = [1]
            else:  # the largest of the a + b values is from sample one (adds b to U) or from sample two
                one, two = table(a - 1, b), table(a, b - 1)
                counts[(a, b)] = [(one[u - b] if 0 <= u - b < len(one) else 0) + (two[u] if u < len(two) else 0)
                                  for u in range(a * b + 1)]
        return counts[(a, b)]

    dist = np.cumsum(table(n, m)) / sum(table(n, m))
    below = np.nonzero(dist <= (1 - level) / 2)[0]
    return int(below[-1]) if below.size else None


def shift_interval(a: np.ndarray, b: np.ndarray, level: float = 0.95) -> tuple[float, float, float]:
    """(Hodges-Lehmann shift of a over b, and its exact Mann-Whitney interval at `level`): for arms whose searches
    share no seeds (irace's), the unpaired counterpart of `paired_worse`. (nan, -inf, inf) with too few searches."""
    a, b = a[~np.isnan(a)], b[~np.isnan(b)]
    diffs = np.sort(np.subtract.outer(a, b).ravel())
    c = mann_whitney_critical(a.size, b.size, level) if a.size and b.size else None
    if c is None:
        return (float(np.median(diffs)) if diffs.size else np.nan), -np.inf, np.inf
    return float(np.median(diffs)), float(diffs[c]), float(diffs[diffs.size - 1 - c])


def _shift(a: tuple[list[int], np.ndarray], b: tuple[list[int], np.ndarray], name: str, points: list[int]) -> str:
    """Arm a's shift over arm b (unpaired) at the given checkpoints, in words."""
    cells = []
    for p in points:
        j = a[0].index(p)
        hl, low, high = shift_interval(a[1][:, j], b[1][:, j])
        call = "above" if low > 0 else "below" if high < 0 else "not apart"
        digits = 3 if np.nanmax(np.abs(a[1])) < 10 else 1
        cells.append(f"at {p} {hl:+.{digits}f} [{low:+.{digits}f}, {high:+.{digits}f}] ({call})")
    return f"shift over {name} (Hodges-Lehmann, exact 95% Mann-Whitney interval; unpaired): " + ", ".join(cells)


def _bands(a: tuple[float, float, float, int], b: tuple[float, float, float, int]) -> str:
    """Whether the [min, max] bands of two arms separate; below 3 seeds each, no call is made."""
    if min(a[3], b[3]) < 3:
        return "too few seeds to call the bands"
    return "bands separate" if a[1] > b[2] or b[1] > a[2] else "bands overlap (not better)"


#: the arms the figure draws (the tables have every arm), with their legend: a dozen overlapping bands hid the
#: default's curve, and tab10 gave two arms of a panel the same colour
PLOTTED = {"cued-turns": "default (mix cued, p-improve+spread)", "cued-pi": "mix cued, p-improve (previous default)",
           "random-cued": "random (mix cued)", "random": "random (mix all)", "irace": "irace 3.5",
           "optuna": "Optuna TPE"}


def _plot(figure: dict[str, dict[str, tuple[list[int], np.ndarray]]], path: Path) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib is not installed (pip install 'pfsm[report]'): no figure", file=sys.stderr)
        return
    panels = [name for name, arms in figure.items() if arms]
    if not panels:
        return
    cols = min(2, len(panels))
    rows = -(-len(panels) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 3.9 * rows), squeeze=False)
    for ax in axes.flat[len(panels):]:
        ax.set_visible(False)
    for ax, name in zip(axes.flat, panels, strict=False):
        arms = {arm: figure[name][arm] for arm in PLOTTED if arm in figure[name]} or figure[name]
        for i, (arm, (points, curves)) in enumerate(arms.items()):
            med = np.nanmedian(curves, axis=0)
            line, = ax.plot(points, med, marker="o", markersize=3, color=plt.get_cmap("tab10")(i % 10),
                            label=f"{PLOTTED.get(arm, arm)} (n={len(curves)})")
            ax.fill_between(points, np.nanmin(curves, axis=0), np.nanmax(curves, axis=0), color=line.get_color(),
                            alpha=0.12)
        ax.set_title(name)
        ax.set_xlabel("simulation runs spent")
        ax.set_ylabel("best-so-far test score")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("median and range over search seeds; scores on 30 fresh test seeds", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scale", choices=sorted(SCALES), default="small")
    parser.add_argument("--runs-dir", type=Path, default=HERE / "runs" / "search_efficiency")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--scenarios", nargs="+", help="only these scenarios (default: all of the scale)")
    parser.add_argument("--arms", nargs="+", help="only these arms")
    parser.add_argument("--report-only", action="store_true", help="no new searches: tables and figures so far")
    parser.add_argument("--seeds", type=int, help="search seeds per chosen scenario and arm (default: the "
                        "scenario's own); more seeds tighten a comparison, and the report reads every seed recorded")
    args = parser.parse_args()
    scale = SCALES[args.scale]
    runs_dir = args.runs_dir / args.scale
    runs_dir.mkdir(parents=True, exist_ok=True)
    chosen = [sc for sc in scale.scenarios if not args.scenarios or sc.name in args.scenarios]
    wall: dict[str, float] = {}
    command = " ".join(["benchmarks/search_efficiency.py", *sys.argv[1:]])
    tests = TestScores(runs_dir / "test_scores.jsonl", scale)
    records = SearchRecords(records_path(args.scale))
    with ProcessPoolExecutor(args.workers) as pool:
        if not args.report_only:
            for seed in range(max(args.seeds or sc.seeds for sc in chosen)):  # seed by seed: a partial run
                for sc in chosen:                                                # covers every arm
                    for arm in sc.arms:
                        if seed >= (args.seeds or sc.seeds) or (args.arms and arm not in args.arms):
                            continue
                        out, spent, resumed = run_arm(sc, arm, seed, scale, runs_dir, pool)
                        if spent is not None:
                            wall[f"{sc.name}/{arm}/{seed}"] = spent
                        # test-score its curve now: the report at the end then only reads the cache
                        traj, points = trajectory_of(arm, out), checkpoints(sc.budget)
                        scores = curve(traj, points, sc.mission, tests, pool)
                        if finished(arm, out):
                            records.put(sc.name, arm, seed, traj, points, scores, spent, resumed)
                        print(f"{sc.name} {arm} seed {seed}: done in {spent or 0:.0f} s ({out}); test curve "
                              + " ".join("-" if v is None else f"{v:.1f}" for v in scores), flush=True)
        text = report(args.scale, scale, runs_dir, pool, wall, command)
    print(text)
    (HERE / "results" / f"search_efficiency_{args.scale}.txt").write_text(text)


if __name__ == "__main__":
    sys.exit(main())
