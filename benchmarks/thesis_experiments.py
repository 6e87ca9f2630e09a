"""The thesis's chapter-4 experiments at thesis scale, resumable, as a report with figures (issue 10).

Prediction: for each base FSM, targets of several kinds (`optimizer.experiments.make_targets`):
params-mild (the thesis's variants of the two most active transitions), removal (every single-state
removal), behaviour (module or parameter changes, added states) and transition (added, removed,
re-routed or re-conditioned transitions), 4 per kind; every target measured on the base's seeds
(common random numbers) and predicted from the base's traces by every estimator, with its bootstrap
interval (ci=True) and ESS. Local search: 10 bases x 30 neighbours drawn as the search draws them;
p_k(N), k = 1..4, against the random and the perfect ranking.

Every run goes through `optimizer.run_store.RunStore` in benchmarks/runs/thesis/<scale>/<mission>/
(traces for the bases, scores only for the targets): a killed experiment loses no completed run, and
running it again continues. The bases and targets are built once (deterministic given --seed) and
stored there (targets-<experiment>.json); `--report-only` rebuilds the report without simulating,
and `--from-csv` rebuilds a committed report from what it publishes (results.csv, plan.json,
sessions.jsonl) alone, in a fresh checkout too.

    B=benchmarks/thesis_experiments.py
    .venv/bin/python $B --scale tiny --mission foraging --experiment prediction
    .venv/bin/python $B --scale full --mission foraging --experiment prediction --workers 2   # run again to continue
    .venv/bin/python $B --scale full --mission foraging --experiment prediction --report-only
    .venv/bin/python $B --scale full --mission shelter --experiment local-search --workers 2

Reports: docs/results/<experiment>-<mission>/ at full scale; at tiny scale under the run directory
(not committed) unless --out is given. Each holds results.csv, PNG figures and report.md.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import csv  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import shlex  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from collections.abc import Callable, Mapping, Sequence  # noqa: E402
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed  # noqa: E402
from dataclasses import asdict, dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks.prediction_quality import AGGREGATION, ELITES, SHELTER  # noqa: E402
from benchmarks.search_efficiency import SearchRecords, best_so_far  # noqa: E402
from estimators import (  # noqa: E402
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
    within_spearman,
)
from optimizer.experiments import PredictionResult, make_targets, prediction_experiment  # noqa: E402
from optimizer.mutations import operator_of  # noqa: E402
from optimizer.run_store import RunStore  # noqa: E402
from sim import SimJob, derive_seeds, run_job  # noqa: E402
from sim.errors import PfsmError  # noqa: E402
from sim.fsm import Variant, emit_fsm, parse_fsm  # noqa: E402
from sim.trace import Trace, TraceSet  # noqa: E402

EXPERIMENTS = ("prediction", "local-search")
MISSIONS = ("foraging", "aggregation", "shelter")
KINDS = {"prediction": ("params-mild", "removal", "behaviour", "transition"), "local-search": ("neighbourhood",)}
#: the thesis's estimators, the seed documents' (wis, pwis) and rdwis (D_WIS with record-weighted states), each with its
#: bootstrap interval
ESTIMATORS = ("naive", "wis", "pwis", "dwis", "dawis", "rdwis", "ire", "pdis", "cwpdis", "model", "dr", "wdr", "mis")
SEARCH_RECORDS = ROOT / "benchmarks/results/search_efficiency_full_searches.jsonl"  # committed
MIN_ACTIVE = 3  # prediction bases of aggregation and shelter: states robots occupy in the base's traces
# The reference system (ARGoS), issue 10: within-base Spearman averaged over the 8 elites, NSE medians
THESIS_SPEARMAN = {"params-mild": {"dwis": 0.70, "dawis": 0.93, "ire": 0.0, "cwpdis": -0.23, "model": 0.13,
                                   "mis": 0.43},
                   "removal": {"dwis": 0.67, "dawis": 0.80, "ire": 0.81, "cwpdis": 0.69, "model": -0.06, "mis": 0.29}}
THESIS_NSE = {"params-mild": {"dwis": 1.28, "dawis": 1.33, "naive": 7.6},
              "removal": {"dawis": 1.42, "dwis": 5.96, "ire": 8.86, "model": 20.1, "naive": 19.9}}
#: issue 10's targets: within-base Spearman per mission and kind; p_3(30)'s share of the way from random to perfect;
#: the coverage of the intervals
SPEARMAN_TARGETS = {"foraging": {"params-mild": 0.85, "removal": 0.9},
                    "aggregation": {"params-mild": 0.85, "removal": 0.9},
                    "shelter": {"params-mild": 0.5, "removal": 0.5}}
P3_TARGET = 0.5
COVERAGE_TARGET = (0.90, 0.97)
Z = 1.96  # interval widening: z x the measured mean's standard error
LEVEL = 0.95  # the coverage the calibrated intervals aim at (the issue: 90-97%)
DISAGREEMENT = "model"  # the estimator whose distance scales the calibrated intervals: the other family
#: the local-search experiment calibrates its intervals per family of the operator that made a neighbour (known
#: before simulating, as the prediction experiment's kinds are); every other operator changes a transition
OPERATOR_FAMILY = {"vary_params": "params", "remove_state": "removal", "add_state": "behaviour",
                   "add_cued_state": "behaviour", "add_cued_state_swap": "behaviour",
                   "replace_with_cued_state": "behaviour", "change_behaviour": "behaviour",
                   "change_behaviour_param": "behaviour", "change_initial_state": "initial state"}
FAMILIES = ("params", "transition", "removal", "behaviour", "initial state")


def calibration_group(row: dict) -> str:
    """The kind of a prediction target; the operator family of a local-search neighbour."""
    if row["kind"] != "neighbourhood":
        return row["kind"]
    return OPERATOR_FAMILY.get(operator_of(row["label"]), "transition")


@dataclass(frozen=True)
class Scale:
    runs: int
    steps: int
    robots: int
    per_kind: int  # targets per kind (removal: every single-state removal)
    neighbours: int  # local search: neighbourhood size N
    prediction_bases: int  # the thesis: 8 elites
    local_bases: int  # the thesis: 10 neighbourhoods


SCALES = {"tiny": Scale(3, 400, 6, 4, 8, 2, 2), "full": Scale(30, 2500, 20, 4, 30, 8, 10)}  # tiny: scores > 0
WANTED = {"prediction": 8, "local-search": 10}


# ---------------------------------------------------------------------------------------------
# Bases


def canonical(text: str) -> str:
    return emit_fsm(parse_fsm(text, max_states=None), with_id=False)


def search_bests(mission: str, search_records: Path = SEARCH_RECORDS) -> list[tuple[str, str, float]]:
    """(name, FSM, test score) from the search benchmark's committed records of its searches from random starts.

    First every search's final best, best first by its score on the 30 test seeds; then, for more
    bases, the best each search held at an earlier checkpoint before its final one, best first.
    """
    records = {(arm, seed): r for (scenario, arm, seed), r in SearchRecords(search_records).records.items()
               if scenario == f"{mission}-random" and arm != "irace"}
    finals, earlier = [], []
    for (arm, seed), r in sorted(records.items()):
        held = []  # (FSM, test score) of the best-so-far at each checkpoint, first to last, distinct
        bests = best_so_far([tuple(p) for p in r["trajectory"]], r["checkpoints"])
        for fsm, score in zip(bests, r["test_curve"], strict=True):
            if fsm is not None and score is not None and (not held or held[-1][0] != fsm):
                held.append((fsm, float(score)))
        if held:
            finals.append((f"{arm}-seed-{seed}", *held[-1]))
        if len(held) > 1:
            earlier.append((f"{arm}-seed-{seed}-earlier", *held[-2]))
    return sorted(finals, key=lambda x: -x[2]) + sorted(earlier, key=lambda x: -x[2])


def candidate_bases(experiment: str, mission: str, search_records: Path) -> list[tuple[str, str]]:
    """(name, canonical FSM) of the bases to try, in order, without duplicates."""
    if mission == "foraging":
        named = list(ELITES.items())
        if experiment == "local-search":  # the 8 elites + the best FSMs the searches found
            named += [(f"search-{n}", fsm) for n, fsm, _ in search_bests("foraging", search_records)]
    else:
        named = [("prediction_quality", AGGREGATION if mission == "aggregation" else SHELTER)]
        named += [(f"search-{n}", fsm) for n, fsm, _ in search_bests(mission, search_records)]
    out: dict[str, str] = {}
    for name, fsm in named:
        out.setdefault(canonical(fsm), name)
    return [(name, fsm) for fsm, name in out.items()]


def active_states(traces: TraceSet) -> int:
    """States robots occupy at some step of the traces."""
    return int(np.unique(traces.state).size)


# ---------------------------------------------------------------------------------------------
# Runs: every one through the RunStore


class Measurer:
    """Scores and traces of FSMs on the common seeds: from the store, else simulated (all missing runs at once).

    `simulate` (a picklable SimJob -> Trace) runs a job; None refuses to simulate (--report-only).
    """

    def __init__(self, store: RunStore, seeds: Sequence[int], executor: Executor | None,
                 simulate: Callable[[SimJob], Trace] | None = run_job) -> None:
        self.store, self.seeds, self.executor, self.simulate = store, list(seeds), executor, simulate
        self.simulated = 0
        self.sim_wall = 0.0

    def ensure(self, texts: Sequence[str], keep_traces: bool, what: str) -> None:
        have = (lambda t, s: self.store.trace(t, s) is not None) if keep_traces else \
            (lambda t, s: self.store.score(t, s) is not None)
        jobs = [(t, s) for t in dict.fromkeys(texts) for s in self.seeds if not have(t, s)]
        if not jobs:
            return
        if self.simulate is None:
            raise PfsmError(f"{len(jobs)} runs of the {what} are missing: run the experiment without --report-only")
        print(f"{what}: {len(jobs)} runs to simulate", file=sys.stderr, flush=True)
        store, started, last = self.store, time.time(), time.time()
        sim_jobs = [(SimJob(t, store.mission, s, store.steps, store.robots), t, s) for t, s in jobs]
        if self.executor is None:
            done = ((t, s, self.simulate(job)) for job, t, s in sim_jobs)
        else:
            futures = {self.executor.submit(self.simulate, job): (t, s) for job, t, s in sim_jobs}
            done = ((*futures[f], f.result()) for f in as_completed(futures))
        for n, (t, s, trace) in enumerate(done, 1):
            store.put(t, s, trace, keep_traces)  # stored the moment it completes
            self.simulated += 1
            if time.time() - last > 60 or n == len(jobs):
                last, rate = time.time(), n / max(time.time() - started, 1e-9)
                print(f"  {what}: {n}/{len(jobs)} runs, {rate:.2f} runs/s, "
                      f"{(len(jobs) - n) / rate / 60:.0f} min left", file=sys.stderr, flush=True)
        self.sim_wall += time.time() - started

    def scores(self, text: str) -> np.ndarray:
        return np.array([self.store.score(text, s) for s in self.seeds], dtype=np.float64)

    def traces(self, text: str) -> TraceSet:
        return TraceSet.from_traces(text, self.store.mission, [self.store.trace(text, s) for s in self.seeds])


# ---------------------------------------------------------------------------------------------
# The plan: bases and targets, built once and stored


def build_plan(run_dir: Path, experiment: str, mission: str, scale: Scale, seed: int, measurer: Measurer,
               max_bases: int, search_records: Path, published: Path | None = None) -> dict:
    """The bases and their targets (FSM, kind, state map, label): read back if stored, else built and stored.

    `published` is the plan a committed report holds (its plan.json): a fresh checkout, which lacks the
    run directory, repeats that report's experiment exactly from it.
    """
    path = run_dir / f"targets-{experiment}.json"
    config = {"experiment": experiment, "mission": mission, "scale": asdict(scale), "seed": seed,
              "max_bases": max_bases}
    if not path.exists() and published is not None and published.exists() \
            and json.loads(published.read_text())["config"] == config:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(published.read_text())
    if path.exists():
        plan = json.loads(path.read_text())
        if plan["config"] != config:
            raise PfsmError(f"{path} was built for {plan['config']}, not {config}: use another run directory")
        return plan
    candidates = candidate_bases(experiment, mission, search_records)
    filtered = mission != "foraging" and experiment == "prediction"  # by their traces' active states
    if not filtered:
        candidates = candidates[:max_bases]
    measurer.ensure([fsm for _, fsm in candidates], True, "bases")  # all at once: the workers stay busy
    bases, skipped = [], []
    for name, fsm in candidates:
        if len(bases) == max_bases:
            break
        traces = measurer.traces(fsm)
        active = active_states(traces)
        if filtered and active < MIN_ACTIVE:
            skipped.append({"name": name, "fsm": fsm, "active_states": active})
            continue
        base, targets = parse_fsm(fsm, max_states=None), []
        for k, kind in enumerate(KINDS[experiment]):
            count = scale.neighbours if kind == "neighbourhood" else scale.per_kind
            rng = np.random.default_rng([seed, len(bases), k])
            targets += [{"kind": kind, "fsm": emit_fsm(v.fsm, with_id=False), "state_map": list(v.state_map),
                         "label": v.label} for v in make_targets(base, traces, kind, count, rng)]
        bases.append({"name": name, "fsm": fsm, "n_states": base.n_states, "active_states": active,
                      "targets": targets})
    plan = {"config": config, "bases": bases, "skipped": skipped}
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(plan, indent=1))
    os.replace(tmp, path)
    return plan


# ---------------------------------------------------------------------------------------------
# The experiment


def run_experiment(experiment: str, mission: str, scale: Scale, run_dir: Path, *, workers: int = 2, seed: int = 0,
                   simulate: Callable[[SimJob], Trace] | None = run_job, max_bases: int | None = None,
                   search_records: Path = SEARCH_RECORDS, published: Path | None = None, estimate: bool = True,
                   ) -> tuple[dict, list[PredictionResult], dict]:
    """Simulate what is missing, then predict (unless not `estimate`): (plan, one PredictionResult per base and
    kind, session times)."""
    started, cpu0 = time.time(), _cpu()
    store = RunStore(run_dir, mission, scale.steps, scale.robots)
    seeds = derive_seeds(seed, scale.runs)
    cap = max_bases or (scale.prediction_bases if experiment == "prediction" else scale.local_bases)
    pool = ProcessPoolExecutor(workers) if workers > 1 and simulate is not None else None
    sim = Measurer(store, seeds, pool, simulate)
    try:
        plan = build_plan(run_dir, experiment, mission, scale, seed, sim, cap, search_records, published)
        sim.ensure([b["fsm"] for b in plan["bases"]], True, "bases")
        sim.ensure([t["fsm"] for b in plan["bases"] for t in b["targets"]], False, "targets")
    except BaseException:
        store.close()
        raise
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    sim_wall = time.time() - started
    m = Measurer(store, seeds, None, None)  # every run is there now: read only
    results = []
    specs = [(name, name, {"ci": True}) for name in ESTIMATORS]
    for b in plan["bases"] if estimate else ():
        base, traces = parse_fsm(b["fsm"], max_states=None), m.traces(b["fsm"])
        for kind in KINDS[experiment]:
            ts = [t for t in b["targets"] if t["kind"] == kind]
            if not ts:
                continue
            variants = plan_variants(ts)
            results.append(prediction_experiment(
                base, mission, kind=kind, estimators=specs, runs=scale.runs, seed=seed, steps=scale.steps,
                robots=scale.robots, targets=variants, base_traces=traces,
                target_scores=[m.scores(t["fsm"]) for t in ts]))
    store.close()
    session = {"experiment": experiment, "date": datetime.datetime.now().isoformat(timespec="seconds"),
               "wall_s": time.time() - started, "cpu_s": _cpu() - cpu0, "sim_wall_s": sim_wall,
               "simulated": sim.simulated, "estimate_wall_s": time.time() - started - sim_wall}
    return plan, results, session


def plan_variants(targets: Sequence[dict]) -> list[Variant]:
    """A plan's targets (its bases' "targets" entries) as the Variants the estimators take."""
    return [Variant(parse_fsm(t["fsm"], max_states=None), tuple(t["state_map"]), t["label"]) for t in targets]


def _cpu() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


# ---------------------------------------------------------------------------------------------
# Rows (the CSV) and the metrics computed from them


def rows_of(plan: dict, results: list[PredictionResult], runs: int) -> list[dict]:
    """One row per (base, target, kind): measured mean, std and standard error; per estimator its
    prediction, interval and ESS."""
    names = {b["fsm"]: b["name"] for b in plan["bases"]}
    rows = []
    for r in results:
        for i, (fsm, label) in enumerate(zip(r.targets, r.labels, strict=True)):
            se = r.measured_se[i]
            row = {"base": names[r.base], "base_mean": r.base_mean, "kind": r.kind, "target": i, "label": label,
                   "runs": runs, "measured_mean": r.measured[i], "measured_std": se * math.sqrt(runs),
                   "measured_se": se}
            for s in r.scores:
                interval = s.intervals[i] if s.intervals else None
                row[f"{s.estimator}_pred"] = s.predictions[i]
                row[f"{s.estimator}_low"] = math.nan if interval is None else interval[0]
                row[f"{s.estimator}_high"] = math.nan if interval is None else interval[1]
                row[f"{s.estimator}_ess"] = math.nan if not s.ess or s.ess[i] is None else s.ess[i]
            row["target_fsm"] = fsm
            rows.append(row)
    return rows


def write_csv(rows: list[dict], path: Path) -> None:
    """One row per target, numbers to 6 significant digits. The report is computed from this file as
    read back, so anyone recomputing from it gets the report's numbers; predictions that agree to 6
    digits are ties there (their differences are floating-point noise: targets the traces cannot
    tell apart), which the ranking metrics break at random in expectation."""
    def cell(x):
        return f"{x:.6g}" if isinstance(x, float) else x

    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows({k: cell(v) for k, v in row.items()} for row in rows)


_TEXT_COLUMNS = ("base", "kind", "label", "target_fsm")


def read_csv(path: Path) -> list[dict]:
    """The rows `write_csv` wrote (numbers as floats, to its 6 significant digits)."""
    with open(path, newline="") as fh:
        return [{k: v if k in _TEXT_COLUMNS else float(v) if v not in ("", "nan") else math.nan
                 for k, v in row.items()} for row in csv.DictReader(fh)]


def _col(rows: list[dict], key: str) -> np.ndarray:
    return np.array([r[key] for r in rows], dtype=np.float64)


def kinds_of(rows: list[dict]) -> list[str]:
    return list(dict.fromkeys(r["kind"] for r in rows))


def spearman_table(rows: list[dict]) -> dict[str, dict[str, tuple[float, int]]]:
    """kind -> estimator -> (within-base Spearman averaged over bases, bases averaged)."""
    out = {}
    for kind in kinds_of(rows):
        sel = [r for r in rows if r["kind"] == kind]
        out[kind] = {e: mean_within_spearman(_col(sel, "measured_mean"), _col(sel, f"{e}_pred"),
                                             [r["base"] for r in sel]) for e in ESTIMATORS}
    return out


def nse_median(rows: list[dict], estimator: str) -> float:
    values = np.asarray(nse(_col(rows, "measured_mean"), _col(rows, f"{estimator}_pred")), dtype=np.float64)
    known = values[~np.isnan(values)]  # an infinite prediction (pdis overflow) counts as a huge error
    return float(np.median(known)) if known.size else math.nan


def coverage(rows: list[dict], estimator: str, widened: bool) -> float:
    return interval_coverage(_col(rows, "measured_mean"), _col(rows, f"{estimator}_low"),
                             _col(rows, f"{estimator}_high"), _col(rows, "measured_se") if widened else None, Z)


def calibrated(rows: list[dict], estimator: str, reference: str | None = None) -> tuple[float, float, float]:
    """(leave-one-base-out coverage, median half-width, factor on all bases) of conformally stretched intervals;
    with `reference`, each side is first widened by the distance to that estimator's prediction."""
    args = (_col(rows, "measured_mean"), _col(rows, f"{estimator}_pred"), _col(rows, f"{estimator}_low"),
            _col(rows, f"{estimator}_high"))
    spread = None if reference is None else np.abs(args[1] - _col(rows, f"{reference}_pred"))
    se = _col(rows, "measured_se")
    cov, width = leave_one_group_out_coverage(*args, [r["base"] for r in rows], se, LEVEL, Z, spread)
    return cov, width, conformal_stretch(needed_stretch(*args, se, Z, spread), LEVEL)


REFERENCE_RANKINGS = ("random", "visible", "perfect")  # the rankings p_k sets the estimators against
#: an estimator where importance sampling sees the target, and where it does not (`invisible_to_is`), the base's mean
#: moved by the target's operator's mean relative gain over the other bases' targets (`operator_gain_predictions`):
#: what a search could learn from the candidates it has measured. Fixed on 2026-12-23 from the first two replicates
#: of each mission (p_k_replicates.py's PREREGISTERED), before their third replicate was simulated
OPERATOR_RANKINGS = {"dwis+op": "dwis", "dawis+op": "dawis"}
RANKINGS = (*ESTIMATORS, *OPERATOR_RANKINGS, *REFERENCE_RANKINGS)  # every ranking p_k_table reports


def invisible_to_is(rows: list[dict]) -> np.ndarray:
    """Targets importance sampling cannot see: dwis predicts the base's mean (to the CSV's 6 digits), as every
    weight is 1 when the base's runs never reach what the target changes."""
    P = _col(rows, "dwis_pred")
    return np.isnan(P) | np.isclose(P, _col(rows, "base_mean"), rtol=1e-6, atol=0)


def operator_of_row(row: dict) -> str:
    """The operator that made a neighbour (from its label; "" without one)."""
    return operator_of(row.get("label", ""))


def operator_gain_predictions(rows: list[dict], estimator: str) -> np.ndarray:
    """Per row: `estimator`'s prediction where importance sampling sees the target; where it does not, the
    base's mean times (1 + the mean of (measured - base mean) / base mean over the targets of the same operator
    from the other bases (cross-fitted: a neighbourhood's own measurements never rank it; the base's mean
    where no other base has the operator). Bases are told apart by `base_name` where rows carry it (replicates
    pooled: the same base's other neighbourhoods are left out too), else by `base`."""
    name = [r.get("base_name", r["base"]) for r in rows]
    ops = [operator_of_row(r) for r in rows]
    gain: dict[tuple[str, str], list[float]] = {}
    for r, b, op in zip(rows, name, ops, strict=True):
        if r["base_mean"] > 0:
            gain.setdefault((b, op), []).append((r["measured_mean"] - r["base_mean"]) / r["base_mean"])
    out = _col(rows, f"{estimator}_pred")
    for i in np.flatnonzero(invisible_to_is(rows)):
        elsewhere = [g for (b, op), gs in gain.items() if op == ops[i] and b != name[i] for g in gs]
        out[i] = rows[i]["base_mean"] * (1 + (float(np.mean(elsewhere)) if elsewhere else 0.0))
    return out


def p_k_by_neighbourhood(rows: list[dict], ks: Sequence[int] = (1, 2, 3, 4), extra: Sequence[str] = (),
                         extra_operator: Mapping[str, str] | None = None) -> list[dict[str, list[float]]]:
    """One dict per neighbourhood (base, with J_orig > 0): ranking (RANKINGS, each name of `extra`, ranked
    by its rows' <name>_pred as an estimator is, and each name of `extra_operator`, an operator ranking over
    the column it names, as OPERATOR_RANKINGS over theirs) -> p_k per k; nan where k > N or the estimator
    predicts nothing there. `rows` hold one neighbourhood per base.

    'visible' is the perfect ranking of what importance sampling sees: the measured means of the targets it
    can see, the base's mean for the others (`invisible_to_is`), so the most any reweighting of the base's
    runs can find. OPERATOR_RANKINGS are cross-fitted over the bases (`operator_gain_predictions`)."""
    out = []
    predictions = {f"{e}_pred": _col(rows, f"{e}_pred") for e in ESTIMATORS}
    operators = {**OPERATOR_RANKINGS, **(extra_operator or {})}
    predictions |= {f"{n}_pred": operator_gain_predictions(rows, e) for n, e in operators.items()}
    predictions |= {f"{e}_pred": _col(rows, f"{e}_pred") for e in extra}
    for base in dict.fromkeys(r["base"] for r in rows):
        at = [i for i, r in enumerate(rows) if r["base"] == base]
        sel = [rows[i] for i in at]
        j0, J = sel[0]["base_mean"], _col(sel, "measured_mean")
        if not j0 > 0:
            continue
        per = {n: [math.nan] * len(ks) for n in (*RANKINGS, *extra, *operators)}
        seen = np.where(invisible_to_is(sel), j0, J)
        for i, k in enumerate(ks):
            if k > J.size:
                continue
            per["random"][i] = p_k_random(j0, J, k)
            per["visible"][i] = p_k(j0, J, seen, k)
            per["perfect"][i] = p_k_perfect(j0, J, k)
            for e in (*ESTIMATORS, *operators, *extra):
                P = predictions[f"{e}_pred"][at]
                if not np.isnan(P).all():  # an undefined prediction ranks last
                    per[e][i] = p_k(j0, J, np.where(np.isnan(P), -np.inf, P), k)
        out.append(per)
    return out


def p_k_table(rows: list[dict], ks: Sequence[int] = (1, 2, 3, 4)) -> dict[str, list[tuple[float, float, int]]]:
    """Ranking (RANKINGS) -> per k: (mean p_k over neighbourhoods, its standard error, count)."""
    return p_k_summary(p_k_by_neighbourhood(rows, ks))


def p_k_summary(per: list[dict[str, list[float]]], names: Sequence[str] = RANKINGS,
                ) -> dict[str, list[tuple[float, float, int]]]:
    """`p_k_table` of `p_k_by_neighbourhood`'s output (its ks, in its order), for the rankings `names`."""
    ks = len(per[0]["random"]) if per else 0
    return {n: [_mean_se([d[n][i] for d in per if not math.isnan(d[n][i])]) for i in range(ks)] for n in names}


def way_to_perfect(table: dict[str, list[tuple[float, float, int]]], estimator: str, k: int = 3) -> float:
    """(random - estimator) / (random - perfect) of the mean p_k: 0 a random ranking, 1 the perfect one."""
    rnd, best, est = (table[n][k - 1][0] for n in ("random", "perfect", estimator))
    return (rnd - est) / (rnd - best) if rnd != best else math.nan


def _share_of_means(trios: np.ndarray) -> float:
    rnd, best, est = trios.mean(axis=0)
    return (rnd - est) / (rnd - best) if rnd != best else math.nan


def way_interval(rows: list[dict], estimator: str, k: int = 3) -> tuple[float, float]:
    """95% bootstrap interval of `way_to_perfect` over the neighbourhoods (what repeats independently)."""
    return share_interval(p_k_by_neighbourhood(rows, (k,)), estimator)


def share_interval(per: list[dict[str, list[float]]], estimator: str, i: int = 0) -> tuple[float, float]:
    """`way_interval` of `p_k_by_neighbourhood`'s output, at its i-th k."""
    trios = [[d[n][i] for n in ("random", "perfect", estimator)] for d in per]
    trios = [t for t in trios if not any(math.isnan(x) for x in t)]
    return group_bootstrap_interval(trios, _share_of_means)


def spearman_interval(rows: list[dict], kind: str, estimator: str) -> tuple[float, float]:
    """95% bootstrap interval over bases of the mean within-base Spearman of `estimator` on `kind`."""
    sel = [r for r in rows if r["kind"] == kind]
    values = within_spearman(_col(sel, "measured_mean"), _col(sel, f"{estimator}_pred"), [r["base"] for r in sel])
    return group_bootstrap_interval(list(values.values()))


def spearman_ceiling(rows: list[dict], kind: str, runs_factor: float = 1.0) -> float:
    """The within-base Spearman a predictor of the true means would expect against these measurements (on
    `runs_factor` times their runs)."""
    sel = [r for r in rows if r["kind"] == kind]
    return noise_ceiling_spearman(_col(sel, "measured_mean"), _col(sel, "measured_se"), [r["base"] for r in sel],
                                  runs_factor=runs_factor)[0]


RUNS_FACTORS = (2, 4, 8, 16, 32, 64)  # how many times the runs a target's measurement could take, for the words


def flat_bases(rows: list[dict], kind: str) -> tuple[int, int]:
    """(bases whose `denoised_means` for `kind` are all equal, bases with at least 2 targets of it)."""
    flat = total = 0
    for base in dict.fromkeys(r["base"] for r in rows):
        sel = [r for r in rows if r["base"] == base and r["kind"] == kind]
        if len(sel) >= 2:
            total += 1
            flat += np.ptp(denoised_means(_col(sel, "measured_mean"), _col(sel, "measured_se"))) == 0
    return flat, total


def runs_to_reach(rows: list[dict], kind: str, target: float) -> int | None:
    """The fewest runs per target (the report's runs x a power of 2, up to 64) at which the Spearman ceiling reaches
    `target`; None if not even 64 times the runs would."""
    runs = int(rows[0]["runs"])
    return next((runs * f for f in RUNS_FACTORS if spearman_ceiling(rows, kind, f) >= target), None)


def best_invisible(rows: list[dict]) -> tuple[int, int]:
    """(neighbourhoods whose best measured target is invisible to importance sampling, neighbourhoods)."""
    hidden = total = 0
    for base in dict.fromkeys(r["base"] for r in rows):
        sel = [r for r in rows if r["base"] == base]
        if sel[0]["base_mean"] > 0:
            total += 1
            hidden += bool(invisible_to_is(sel)[np.argmax(_col(sel, "measured_mean"))])
    return hidden, total


def visible_sentence(rows: list[dict], table: dict[str, list[tuple[float, float, int]]], k: int = 3) -> str:
    """The IS-visible oracle's share at k (from `p_k_table(rows)`), with its interval, and how often the best
    neighbour is invisible."""
    way = way_to_perfect(table, "visible", k)
    hidden, total = best_invisible(rows)
    return (f"The IS-visible oracle ranks the targets importance sampling can see (dwis's prediction differs from "
            f"the base's mean) by their measured means and the others at the base's mean: the most any reweighting "
            f"of the base's runs can find (it knows the measured means, as the perfect ranking does). "
            f"At k = {k} it goes {fmt(100 * way, 0)} % "
            f"{_interval(way_interval(rows, 'visible', k), 100, 0)} of the way from random to perfect; the best "
            f"neighbour is invisible in {hidden} of {total} neighbourhoods.")


def operator_sentence(rows: list[dict], table: dict[str, list[tuple[float, float, int]]], k: int = 3) -> str:
    """What OPERATOR_RANKINGS are, and their shares at k (from `p_k_table(rows)`) beside their estimators'."""
    per = p_k_by_neighbourhood(rows, (k,))  # once for both intervals
    cells = [f"{n} {fmt(100 * way_to_perfect(table, n, k), 0)} % {_interval(share_interval(per, n), 100, 0)} "
             f"(plain {e} {fmt(100 * way_to_perfect(table, e, k), 0)} %)" for n, e in OPERATOR_RANKINGS.items()]
    return ("The operator rankings (dwis+op, dawis+op) rank what importance sampling sees by the estimator and the "
            "rest by the base's mean moved by their operator's mean relative gain on the other bases' "
            "neighbourhoods (cross-fitted: a neighbourhood's own measurements never rank it), what a search "
            f"could learn from the candidates it measured. At k = {k}: " + "; ".join(cells) + ".")


def p_k_ceiling(rows: list[dict], k: int = 3) -> tuple[float, float, float, float]:
    """(random, oracle, perfect, the oracle's share of the way from random to perfect): mean p_k over the
    neighbourhoods, each measured again in simulation around its `denoised_means` (`estimators.p_k_noise_ceiling`)."""
    trios = []
    for base in dict.fromkeys(r["base"] for r in rows):
        sel = [r for r in rows if r["base"] == base]
        if sel[0]["base_mean"] > 0 and k <= len(sel):
            trios.append(p_k_noise_ceiling(sel[0]["base_mean"], _col(sel, "measured_mean"), _col(sel, "measured_se"),
                                           k))
    if not trios:
        return math.nan, math.nan, math.nan, math.nan
    rnd, oracle, perfect = (float(x) for x in np.mean(trios, axis=0))
    return rnd, oracle, perfect, (rnd - oracle) / (rnd - perfect) if rnd != perfect else math.nan


def _mean_se(values: list[float]) -> tuple[float, float, int]:
    if not values:
        return math.nan, math.nan, 0
    x = np.asarray(values)
    return float(x.mean()), float(x.std(ddof=1) / math.sqrt(x.size)) if x.size > 1 else math.nan, int(x.size)


def signal_to_noise(rows: list[dict], kind: str) -> float:
    """Median over bases of (std of the targets' measured means) / (their rms standard error); < ~1: noise."""
    ratios = []
    for base in dict.fromkeys(r["base"] for r in rows if r["kind"] == kind):
        sel = [r for r in rows if r["kind"] == kind and r["base"] == base]
        if len(sel) < 2:
            continue
        noise = math.sqrt(float(np.nanmean(_col(sel, "measured_se") ** 2)))
        spread = float(np.std(_col(sel, "measured_mean"), ddof=1))
        ratios.append(spread / noise if noise > 0 else (math.inf if spread > 0 else math.nan))
    return float(np.nanmedian(ratios)) if ratios and not np.all(np.isnan(ratios)) else math.nan


# ---------------------------------------------------------------------------------------------
# Figures


def figures(rows: list[dict], out: Path, experiment: str) -> list[str]:
    """The PNG figures (file names); none if matplotlib is missing."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib is not installed (pip install 'pfsm[report]'): no figures", file=sys.stderr)
        return []
    names, kinds = [], kinds_of(rows)
    # NSE boxplots per estimator, one panel per kind
    fig, axes = plt.subplots(len(kinds), 1, figsize=(11, 3.2 * len(kinds)), squeeze=False)
    for ax, kind in zip(axes[:, 0], kinds, strict=True):
        sel = [r for r in rows if r["kind"] == kind]
        data = []
        for e in ESTIMATORS:
            v = np.asarray(nse(_col(sel, "measured_mean"), _col(sel, f"{e}_pred")), dtype=np.float64).ravel()
            data.append(np.maximum(v[np.isfinite(v)], 1e-6))
        ax.boxplot(data, tick_labels=list(ESTIMATORS))
        ax.set_yscale("log")
        ax.set_ylabel("NSE (log; 0 at 1e-6)")
        ax.set_title(f"{kind}: normalised squared error per target ({len(sel)} targets)")
    fig.subplots_adjust(left=0.07, right=0.98, bottom=0.05, top=0.96, hspace=0.35)
    fig.savefig(out / "nse_boxplot.png", dpi=90)
    plt.close(fig)
    names.append("nse_boxplot.png")
    # estimate vs measured, one figure per kind, one panel per estimator, the diagonal
    for kind in kinds:
        sel = [r for r in rows if r["kind"] == kind]
        J = _col(sel, "measured_mean")
        bases = list(dict.fromkeys(r["base"] for r in sel))
        colour = [bases.index(r["base"]) for r in sel]
        cols = -(-len(ESTIMATORS) // 2)
        fig, axes = plt.subplots(2, cols, figsize=(3.2 * cols, 6.6), squeeze=False)
        for ax in axes.ravel()[len(ESTIMATORS):]:
            ax.set_visible(False)
        for ax, e in zip(axes.ravel(), ESTIMATORS, strict=False):
            P, lo, hi = _col(sel, f"{e}_pred"), _col(sel, f"{e}_low"), _col(sel, f"{e}_high")
            ok = np.isfinite(P)
            title = e
            if ok.any():
                # both axes span the measured range (padded): a few wild predictions must not flatten the
                # rest into a line; those beyond it sit on the edge as triangles, counted in the title
                pad = 0.25 * max(float(np.ptp(J)), 1e-9)
                lim = (float(J.min()) - pad, float(J.max()) + pad)
                shown = np.clip(P, *lim)
                err = np.vstack([np.clip(P - lo, 0, None), np.clip(hi - P, 0, None)])[:, ok]
                ax.errorbar(J[ok], shown[ok], yerr=np.nan_to_num(err), fmt="none", ecolor="0.75", lw=0.8, zorder=1)
                c = np.asarray(colour)
                for mask, marker in ((ok & (P >= lim[0]) & (P <= lim[1]), "o"), (ok & (P > lim[1]), "^"),
                                     (ok & (P < lim[0]), "v")):
                    ax.scatter(J[mask], shown[mask], c=c[mask], cmap="tab10", vmin=0, vmax=9, s=14, marker=marker,
                               zorder=2)
                ax.plot(lim, lim, "k--", lw=0.8)
                ax.set_xlim(lim)
                ax.set_ylim(lim)
                off = int((ok & ((P > lim[1]) | (P < lim[0]))).sum())
                title = f"{e} ({off} off scale)" if off else e
            ax.set_title(title, fontsize=9)
            ax.tick_params(labelsize=7)
        fig.supxlabel("measured mean score")
        fig.supylabel("prediction (bars: bootstrap interval)")
        fig.suptitle(f"{kind}: estimate vs measured, colour = base, dashed = diagonal, triangles = off scale")
        fig.subplots_adjust(left=0.06, right=0.99, bottom=0.09, top=0.9, wspace=0.25, hspace=0.3)
        name = f"scatter_{kind}.png"
        fig.savefig(out / name, dpi=80)
        plt.close(fig)
        names.append(name)
    if experiment == "local-search":
        table = p_k_table(rows)
        ks = np.arange(1, 5)
        fig, ax = plt.subplots(figsize=(8, 5))
        for n, cells in table.items():
            mean, se = np.array([c[0] for c in cells]), np.array([c[1] for c in cells])
            if n in REFERENCE_RANKINGS:
                lines = {"random": "--", "visible": "-.", "perfect": ":"}
                style = dict(color="0.5" if n == "visible" else "k", ls=lines[n], lw=2, marker="o", ms=3)
            elif n in OPERATOR_RANKINGS:  # thick, in colours tab20 leaves to no estimator
                style = dict(color={"dwis+op": "crimson", "dawis+op": "navy"}[n], marker="P", ms=5, lw=2.2)
            else:  # 13 estimators: a colour of tab20 and a marker each, so that no two look alike
                i = ESTIMATORS.index(n)
                style = dict(color=plt.get_cmap("tab20")(i % 20), marker="os^Dv<>"[i % 7], ms=4, lw=1.2)
            ax.errorbar(ks + (0 if n in REFERENCE_RANKINGS else 0.02 * (RANKINGS.index(n) - 6)), mean,
                        yerr=np.nan_to_num(se), capsize=3, label="IS-visible oracle" if n == "visible" else n,
                        **style)
        ax.set_xticks(ks)
        ax.set_xlabel("k (neighbours simulated, best predicted first)")
        ax.set_ylabel("p_k(N) = (J_orig - best J in top k) / J_orig  (lower is better)")
        ax.axhline(0, color="0.6", lw=0.6)
        ax.set_title("p_k(N): mean over neighbourhoods, bars: standard error")
        ax.legend(fontsize=7, ncol=2)
        fig.subplots_adjust(left=0.11, right=0.98, bottom=0.1, top=0.93)
        fig.savefig(out / "p_k.png", dpi=90)
        plt.close(fig)
        names.append("p_k.png")
    return names


# ---------------------------------------------------------------------------------------------
# The report


def fmt(x: float | None, digits: int = 2) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    if round(x, digits) == 0:
        x = 0.0  # no "-0"
    return f"{x:.{digits}f}" if abs(x) < 1000 else f"{x:.3g}"


def _interval(interval: tuple[float, float], scale: float = 1, digits: int = 2) -> str:
    return f"[{fmt(scale * interval[0], digits)}, {fmt(scale * interval[1], digits)}]"


def _md_table(header: list[str], lines: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + ["| " + " | ".join(x) + " |"
                                                                             for x in lines]


def _best(values: dict[str, float], lowest: bool = False, bases: dict[str, int] | None = None) -> str:
    """'name (value)' of the best defined value, or 'none defined'; with `bases` (how many bases each value
    averages), a best defined on fewer bases than others says so."""
    defined = {k: v for k, v in values.items() if v is not None and not math.isnan(v)}
    if not defined:
        return "none defined"
    name = (min if lowest else max)(defined, key=defined.get)
    most = max(bases.values()) if bases else 0
    fewer = f", on {bases[name]} of {most} bases" if bases and bases[name] < most else ""
    return f"{name} ({fmt(defined[name])}{fewer})"


def _best_ranking(table: dict[str, tuple[float, int]]) -> str:
    """`_best` of a kind's within-base Spearman correlations (estimator -> (mean, bases))."""
    return _best({e: table[e][0] for e in ESTIMATORS}, bases={e: table[e][1] for e in ESTIMATORS})


SPEARMAN_TIE = 0.05  # mean within-base Spearman correlations closer than this are called even in the words


def _compare(a: float, b: float, better: str, worse: str, tie: float = 0.0, even: str = "") -> str:
    """`better` if a > b by more than `tie`, `even` if within it, else `worse`."""
    if math.isnan(a) or math.isnan(b):
        return "undefined here"
    return even if tie and abs(a - b) <= tie else (better if a > b else worse)


def thesis_comparison(rows: list[dict], mission: str, experiment: str) -> list[str]:
    """The thesis's findings against ours, in words."""
    sp, kinds = spearman_table(rows), kinds_of(rows)
    out = []
    if experiment == "local-search":
        table = p_k_table(rows)
        best = min(ESTIMATORS, key=lambda e: np.nan_to_num(table[e][0][0], nan=np.inf))
        out.append(f"- Local search: the thesis asks whether simulating an estimator's top k of N neighbours finds "
                   f"the best one. Here the lowest mean p_1 is {best}'s ({fmt(table[best][0][0], 3)}), against "
                   f"{fmt(table['random'][0][0], 3)} for a random ranking and {fmt(table['perfect'][0][0], 3)} for "
                   f"the perfect one; at k = 4: {best} {fmt(table[best][3][0], 3)}, random "
                   f"{fmt(table['random'][3][0], 3)}, perfect {fmt(table['perfect'][3][0], 3)}.")
        way = {e: way_to_perfect(table, e) for e in ESTIMATORS}
        out.append("- p_3(30), the share of the way from the random ranking to the perfect one (the issue's target: "
                   "at least 50 %): " + ", ".join(f"{e} {way[e]:.0%}" for e in ESTIMATORS if np.isfinite(way[e]))
                   + f"; the best: {max((e for e in way if np.isfinite(way[e])), key=way.get, default='none')}.")
        return out
    if "params-mild" in kinds:
        sel = [r for r in rows if r["kind"] == "params-mild"]
        d, n = nse_median(sel, "dwis"), nse_median(sel, "naive")
        verdict = _compare(n, d, "reproduced (dwis closer)", "not reproduced (dwis not closer)")
        out.append(f"- Parameter variants, values: the thesis finds D_WIS far closer than naive (NSE median 1.28 vs "
                   f"7.6); here dwis {fmt(d)} vs naive {fmt(n)}: {verdict}.")
        v = {e: sp["params-mild"][e][0] for e in ESTIMATORS}
        out.append(f"- Parameter variants, ranking within a base: the thesis has dawis 0.93, dwis 0.70, mis 0.43, "
                   f"ire 0 (it sees no parameter); here dawis {fmt(v['dawis'])}, dwis {fmt(v['dwis'])}, mis "
                   f"{fmt(v['mis'])}, ire {fmt(v['ire'])}; the best here: {_best_ranking(sp['params-mild'])}.")
    if "removal" in kinds:
        sel = [r for r in rows if r["kind"] == "removal"]
        med = {e: nse_median(sel, e) for e in ESTIMATORS}
        v = {e: sp["removal"][e][0] for e in ESTIMATORS}
        ire_vs_dwis = _compare(v["ire"], v["dwis"], "beats D_WIS (reproduced)", "does not beat D_WIS", SPEARMAN_TIE,
                               f"ties with D_WIS (within {SPEARMAN_TIE})")
        out.append(f"- Removals, ranking within a base: the thesis has ire 0.81, dawis 0.80, cwpdis 0.69, dwis 0.67 "
                   f"(IRE beats D_WIS); here ire {fmt(v['ire'])}, dawis {fmt(v['dawis'])}, cwpdis "
                   f"{fmt(v['cwpdis'])}, dwis {fmt(v['dwis'])}: IRE "
                   f"{ire_vs_dwis}; "
                   f"the best here: {_best_ranking(sp['removal'])}.")
        out.append(f"- Removals, values: the thesis's NSE medians are dawis 1.42, dwis 5.96, ire 8.86, naive 19.9, "
                   f"model 20.1; here dawis {fmt(med['dawis'])}, dwis {fmt(med['dwis'])}, ire {fmt(med['ire'])}, "
                   f"naive {fmt(med['naive'])}, model {fmt(med['model'])}; the lowest here: "
                   f"{_best(med, lowest=True)}.")
    if mission == "shelter" and "params-mild" in kinds:
        out.append(f"- Shelter: in the thesis no estimator ranks variants within a base better than chance (on bases "
                   f"found by a random search); here the best within-base Spearman on variants: "
                   f"{_best_ranking(sp['params-mild'])}.")
    notes = {"behaviour": "importance sampling cannot see a changed behaviour module (same transition likelihood)",
             "transition": "changed conditions and ends are seen by importance sampling only where they change the "
                           "step likelihood of the recorded decisions"}
    for kind, note in notes.items():
        if kind in kinds:
            out.append(f"- {kind} targets (not in the thesis): the best within-base Spearman: "
                       f"{_best_ranking(sp[kind])}; {note}.")
    return out


def resolution(value: float, interval: tuple[float, float], target: float) -> str:
    """Where a value and its 95% interval stand against a lower-bound target: 'met', 'met, not resolved' (the
    interval reaches below), 'not resolved' (short, the interval holds the target) or 'missed' (it lies below)."""
    low, high = interval
    if value >= target:
        return "met" if low >= target else "met, not resolved"
    return "not resolved" if high >= target else "missed"


def target_lines(rows: list[dict], mission: str, experiment: str) -> list[str]:
    """Each of issue 10's targets this report measures: the best estimator and dwis with their 95% bootstrap
    intervals over bases (neighbourhoods), the noise ceiling, the verdict."""
    def verdict(best: float, interval: tuple[float, float], target: float, ceiling: float, over: str,
                unit: str = "", needed: str = "") -> str:
        scale = 100 if unit else 1  # a share in points of %, or a correlation
        digits = 0 if unit else 2
        ci = f"the 95% interval over the {over} {_interval(interval, scale, digits)}"
        state = resolution(best, interval, target)
        if state == "met":
            return f"met ({ci})"
        if state == "met, not resolved":
            return f"met on these {over}, not resolved: {ci} reaches below it"
        side = "below" if ceiling >= best else "above"  # above: the estimator's luck on few targets
        short = (f"{fmt(scale * (target - best), digits)}{' points' if unit else ''} short "
                 f"({fmt(scale * abs(ceiling - best), digits)} {side} the ceiling)")
        gap = (f"not resolved: {short}, but {ci} holds the target" if state == "not resolved" else
               f"missed, {short}: {ci} lies below the target")
        if ceiling < target:
            return (f"{gap}; the ceiling is below the target too: with these measurements not even the true means "
                    f"would be seen to meet it{needed}")
        return f"{gap}; the ceiling is above the target, so the estimators fall short, not the measurements"

    out = []
    if experiment == "prediction":
        sp = spearman_table(rows)
        for kind, target in SPEARMAN_TARGETS[mission].items():
            if kind not in sp:
                continue
            values = {e: sp[kind][e][0] for e in ESTIMATORS}
            defined = {e: v for e, v in values.items() if not math.isnan(v)}
            best = max(defined, key=defined.get) if defined else None
            ceiling = spearman_ceiling(rows, kind)
            needed = ""
            if best and defined[best] < target and ceiling < target:
                runs = runs_to_reach(rows, kind, target)
                flat = flat_bases(rows, kind)
                needed = (f" (the ceiling reaches {fmt(target)} at {runs} runs per target)" if runs else
                          f" (not even at {int(rows[0]['runs']) * RUNS_FACTORS[-1]} runs per target: on {flat[0]} of "
                          f"{flat[1]} bases the targets' measured spread is within their noise, so the ceiling takes "
                          f"their true means as equal)")
            interval = spearman_interval(rows, kind, best) if best else (math.nan, math.nan)
            out.append(f"- {kind}, within-base Spearman at least {fmt(target)}: best {_best_ranking(sp[kind])} "
                       f"{_interval(interval)}, dwis {fmt(values['dwis'])} "
                       f"{_interval(spearman_interval(rows, kind, 'dwis'))}; ceiling {fmt(ceiling)}; "
                       + (verdict(defined[best], interval, target, ceiling, "bases", needed=needed) if best
                          else "undefined") + ".")
    else:
        table = p_k_table(rows)
        ways = {e: way_to_perfect(table, e) for e in ESTIMATORS}
        defined = {e: v for e, v in ways.items() if not math.isnan(v)}
        ceiling, visible = p_k_ceiling(rows, 3)[3], way_to_perfect(table, "visible")
        if defined:
            best = max(defined, key=defined.get)
            interval = way_interval(rows, best)
            out.append(f"- p_3({len(rows) // max(1, len({r['base'] for r in rows}))}) at least {P3_TARGET:.0%} of the "
                       f"way from random to perfect: best {best} ({fmt(100 * defined[best], 0)} % "
                       f"{_interval(interval, 100, 0)}), dwis {fmt(100 * ways['dwis'], 0)} % "
                       f"{_interval(way_interval(rows, 'dwis'), 100, 0)}; the oracle's ceiling "
                       f"{fmt(100 * ceiling, 0)} %, the IS-visible oracle {fmt(100 * visible, 0)} %; "
                       + verdict(defined[best], interval, P3_TARGET, ceiling, "neighbourhoods", unit="%")
                       + ("; not even the IS-visible oracle reaches it: the targets importance sampling cannot see "
                          "hold too many of the bests" if visible < P3_TARGET else "") + ".")
        if defined and not ways["dwis"] >= P3_TARGET:
            out.append(f"- Why the D_WIS family falls short of the IS-visible oracle: D_WIS's predicted gains follow "
                       f"how far a change moves its weights, not what the change does (the time confound of its "
                       f"weights; [docs/estimators.md](../../estimators.md), "
                       f"\"Why: the time confound of D_WIS's weights\", and "
                       f"`benchmarks/results/dwis_time_confound_{mission}.txt`).")
    low, high = COVERAGE_TARGET
    groups = ([g for g in FAMILIES if any(calibration_group(r) == g for r in rows)] if experiment == "local-search"
              else kinds_of(rows))
    cells = []
    for g in groups:
        sel = [r for r in rows if calibration_group(r) == g]
        cov = calibrated(sel, "dwis", DISAGREEMENT)[0]
        cells.append(f"{g} {fmt(100 * coverage(sel, 'dwis', True), 0)} -> {fmt(100 * cov, 0)} %")
    out.append(f"- Interval coverage {low:.0%}-{high:.0%}, dwis, bootstrap (widened) -> calibrated by disagreement "
               f"(leave one base out): " + ", ".join(cells) + "; the calibrated intervals meet it by construction "
               "wherever a factor exists, their widths are in the tables above.")
    return out


def write_report(out: Path, plan: dict, rows: list[dict], experiment: str, mission: str, scale_name: str,
                 command: str, sessions: list[dict], figure_names: list[str]) -> Path:
    scale = Scale(**plan["config"]["scale"])
    kinds = kinds_of(rows)
    bases = plan["bases"]
    wanted = WANTED[experiment]
    per_kind = {k: sum(r["kind"] == k for r in rows) for k in kinds}
    cap = plan["config"]["max_bases"]
    wall = sum(s["wall_s"] for s in sessions)
    cpu = sum(s["cpu_s"] for s in sessions)
    simulated = sum(s["simulated"] for s in sessions)
    sim_wall = sum(s["sim_wall_s"] for s in sessions if s["simulated"])
    stored = (len(bases) + len(rows)) * scale.runs
    lines = [f"# {experiment} experiment, {mission} ({scale_name} scale)", "",
             f"Generated by `benchmarks/thesis_experiments.py` on {datetime.date.today().isoformat()}. Command:", "",
             f"    {command}", "",
             "## What was run", "",
             f"- Scale: {scale_name}: {scale.runs} runs x {scale.steps} steps x {scale.robots} robots for every FSM "
             f"(the base and each target, on the same {scale.runs} seeds derived from seed "
             f"{plan['config']['seed']}); {stored} runs in all.",
             f"- Bases: {len(bases)} (the thesis: {wanted})"
             + ("" if len(bases) >= wanted else f"; **fewer than the thesis's {wanted}**: "
                + (f"this scale takes at most {cap}" if len(bases) == cap else
                   "no more candidates" + (f" with at least {MIN_ACTIVE} active states" if plan["skipped"] else "")
                   + " were available"))
             + ".",
             "- Targets: " + ", ".join(f"{k} {n}" for k, n in per_kind.items())
             + (f" (up to {scale.per_kind} per kind; removal: every single-state removal)" if experiment == "prediction"
                else f" (N = {scale.neighbours} neighbours per base, drawn as the search draws them)") + ".",
             "- Plan: [plan.json](plan.json), every base's and target's FSM; in a fresh checkout (no run directory) "
             "the same command repeats this experiment from it.",
             "- Recording: [report.rrd](report.rrd) (`rerun report.rrd`, rerun 0.41): this report and its figures' "
             "data (estimate-vs-measured scatters per kind and estimator, NSE medians"
             + (", p_k(N) curves" if experiment == "local-search" else "") + ").",
             f"- Estimators (each with its bootstrap interval over runs, ci=True, 200 resamples, 95%, and ESS): "
             f"{', '.join(ESTIMATORS)}.",
             f"- Machine: {os.cpu_count()} CPUs, {platform.machine()}, {platform.platform()}, python "
             f"{platform.python_version()}. Time over {len(sessions)} session(s) (a resumed or report-only "
             f"invocation is a session): wall {_duration(wall)}, CPU {_duration(cpu)} (workers included); "
             f"{simulated} runs simulated in {_duration(sim_wall)} of wall"
             + (f" ({simulated / sim_wall:.2f} runs/s)" if sim_wall > 0 else "") + ".",
             ]
    if scale_name != "full":
        lines.append("- **Not thesis scale**: the numbers below check the machinery; they are no finding.")
    lines += ["", "Sessions (a killed session records nothing; its completed runs count in the next one's "
              "stored runs, not in its simulated ones):", ""]
    lines += _md_table(["date", "command", "runs simulated", "wall", "CPU"],
                       [[x["date"], f"`{x.get('command', '')}`", str(x["simulated"]), _duration(x["wall_s"]),
                         _duration(x["cpu_s"])] for x in sessions])
    lines += ["", "Bases:", ""]
    means = {}
    for r in rows:
        means[r["base"]] = r["base_mean"]
    lines += _md_table(["base", "states", "active states", "mean score", "targets"],
                       [[b["name"], str(b["n_states"]), str(b["active_states"]), fmt(means.get(b["name"]), 3),
                         str(len(b["targets"]))] for b in bases])
    if plan["skipped"]:
        lines += ["", f"Left out (fewer than {MIN_ACTIVE} active states): "
                  + ", ".join(f"{s['name']} ({s['active_states']})" for s in plan["skipped"]) + "."]
    sp = spearman_table(rows)
    lines += ["", "## Ranking within a base: Spearman", "",
              "Spearman correlation of predictions with measured means over the targets of one base and kind, "
              "averaged over bases (in brackets: bases where it is defined; undefined where the predictions or "
              "the measurements are all equal: naive, and ire on anything but removals, where the thesis reports 0). "
              "Signal/noise: median over bases of the spread of "
              "the targets' measured means over their standard error; below ~1 the targets differ by less than "
              "the measurement noise, and no ranking can be checked. Ceiling: the within-base Spearman that a "
              "predictor of every target's *true* mean would expect against these measurements "
              "(`estimators.noise_ceiling_spearman`: the true means guessed by shrinking each base's measured means "
              "until their spread is the measured one less the noise's, then measured again in simulation with the "
              "targets' standard errors); no estimator can be expected above it.", ""]
    lines += _md_table(["kind", *ESTIMATORS, "signal/noise", "ceiling"],
                       [[k] + [f"{fmt(sp[k][e][0])} ({sp[k][e][1]})" for e in ESTIMATORS]
                        + [fmt(signal_to_noise(rows, k)), fmt(spearman_ceiling(rows, k))] for k in kinds])
    lines += ["", "## Values: NSE medians", "",
              "Median over targets of the normalised squared error (J - P)^2 / J (P^2 where J = 0).", ""]
    lines += _md_table(["kind", *ESTIMATORS], [[k] + [fmt(nse_median([r for r in rows if r["kind"] == k], e))
                                                      for e in ESTIMATORS] for k in kinds])
    lines += ["", "## Interval coverage", "",
              f"Share of targets whose measured mean lies inside the estimator's 95% bootstrap interval: raw / "
              f"widened. The measured mean is itself an estimate (standard error se = std / sqrt({scale.runs})), "
              f"so the widened check extends each interval by {Z} se on both sides: a target is covered when the "
              f"interval reaches the measured mean's own 95% interval. The issue's goal is 90-97%.", ""]
    def by_kind(cell: Callable[[list[dict], str], str], by_family: bool = False) -> list[str]:
        """A table: a row per kind (`by_family`: per `calibration_group`), a column per estimator."""
        group = calibration_group if by_family else (lambda r: r["kind"])
        families = by_family and experiment == "local-search"  # (a prediction target's group is its kind)
        names = [f for f in FAMILIES if any(group(r) == f for r in rows)] if families else kinds
        return _md_table(["kind", *ESTIMATORS], [[g] + [cell(sel, e) for e in ESTIMATORS] for g in names
                                                 for sel in [[r for r in rows if group(r) == g]]])

    def calibrated_cell(reference: str | None) -> Callable[[list[dict], str], str]:
        def cell(sel: list[dict], e: str) -> str:
            cov, width, factor = calibrated(sel, e, reference)
            return f"{fmt(100 * cov, 0)} / {fmt(width, 2)} / x{fmt(factor, 1)}"
        return cell

    lines += by_kind(lambda sel, e: f"{fmt(100 * coverage(sel, e, False), 0)} / {fmt(100 * coverage(sel, e, True), 0)}")
    lines += ["", "## Calibrated intervals", "",
              f"The bootstrap intervals above resample the base's runs, so they hold the sampling noise of the "
              f"prediction but not its bias: the error of a target the traces say little about. Split-conformal "
              f"calibration stretches every interval about its prediction by one factor per estimator and kind, "
              f"the smallest that would have covered {LEVEL:.0%} of the calibration targets (finite-sample "
              f"quantile; `estimators.conformal_stretch`). Checked honestly, leave one base out: each base's "
              f"targets are covered with the factor learned on the other bases only "
              f"(`estimators.leave_one_group_out_coverage`; the measured mean's own noise allowed for as in the "
              f"widened check). Cells: coverage / median half-width of the stretched interval (score units) / "
              f"factor learned on all bases. inf: some targets' intervals have no width on the side they miss, "
              f"or too few targets for the level."
              + (" The neighbourhood mixes every operator: its kinds here are the operator's family "
                 "(`OPERATOR_FAMILY`; the family is known before simulating, like the prediction experiment's "
                 "kinds)." if experiment == "local-search" else ""), ""]
    lines += by_kind(calibrated_cell(None), by_family=True)
    lines += ["", f"Scaled by disagreement: the same calibration, with each interval's sides first widened by "
              f"the distance between the estimator's prediction and `{DISAGREEMENT}`'s, which models the "
              f"environment instead of reweighting runs (normalised conformal scores; `spread` of "
              f"`estimators.needed_stretch`). A target the two families disagree on is one the traces say little "
              f"about, so it gets a wide interval and the others narrow ones. (`{DISAGREEMENT}`'s own column is "
              f"the plain calibration.) Cells as above.", ""]
    lines += by_kind(calibrated_cell(DISAGREEMENT), by_family=True)
    lines += ["", f"For scale: the median standard deviation of one run's score over the targets is "
              f"{fmt(_nanmedian(_col(rows, 'measured_std')), 2)}."]
    lines += ["", "## Effective sample size", "", "Median ESS over targets (- for estimators without weights).", ""]
    lines += by_kind(lambda sel, e: fmt(_nanmedian(_col(sel, f"{e}_ess")), 1))
    if experiment == "local-search":
        table = p_k_table(rows)
        lines += ["", "## p_k(N)", "",
                  f"p_k(N) = (J_orig - best measured J among the k neighbours ranked best by the estimator) / J_orig, "
                  f"N = {scale.neighbours}; lower is better, negative = an improvement found. Mean over "
                  f"neighbourhoods +- standard error (count).", ""]
        lines += _md_table(["ranking", *(f"k={k}" for k in range(1, 5))],
                           [[n] + [f"{fmt(c[0], 3)} +- {fmt(c[1], 3)} ({c[2]})" for c in cells]
                            for n, cells in table.items()])
        rnd, oracle, perfect, way = p_k_ceiling(rows, 3)
        lines += ["", "The perfect ranking's best is the luckiest of N noisy means, above the best true mean. The "
                  "noise ceiling (`estimators.p_k_noise_ceiling`): each neighbourhood's true means guessed as for the "
                  "Spearman ceiling and measured again in simulation, a ranking by the true means (the oracle) "
                  f"against the random and the perfect ranking of each new measurement. At k = 3: random "
                  f"{fmt(rnd, 3)}, oracle {fmt(oracle, 3)}, perfect {fmt(perfect, 3)}: the oracle goes "
                  f"{fmt(100 * way, 0)} % of the way from random to perfect (k = 1, 2, 4: "
                  + ", ".join(f"{fmt(100 * p_k_ceiling(rows, k)[3], 0)} %" for k in (1, 2, 4))
                  + "), the most an estimator can be expected to go here."]
        lines += ["", visible_sentence(rows, table), "", operator_sentence(rows, table)]
    if experiment == "prediction":
        lines += ["", "## The thesis (ARGoS) beside this run", "",
                  "Within-base Spearman and NSE medians for parameter variants and removals; thesis values from "
                  "issue 10 (8 foraging elites in ARGoS); - where the thesis gives none.", ""]
        cells = []
        for e in ESTIMATORS:
            line = [e]
            for k in ("params-mild", "removal"):
                sel = [r for r in rows if r["kind"] == k]
                here_sp = fmt(sp[k][e][0]) if k in sp else "-"
                line += [fmt(THESIS_SPEARMAN[k].get(e)), here_sp, fmt(THESIS_NSE[k].get(e)),
                         fmt(nse_median(sel, e)) if sel else "-"]
            cells.append(line)
        lines += _md_table(["estimator", "variants Spearman thesis", "here", "variants NSE thesis", "here",
                            "removals Spearman thesis", "here", "removals NSE thesis", "here"], cells)
    lines += ["", "## Against the issue's targets", "",
              "In brackets: 95% percentile-bootstrap intervals over the "
              + ("bases" if experiment == "prediction" else "neighbourhoods")
              + ", which are what repeats independently here. A target is resolved when the best estimator's "
              "interval lies on one side of it. The best is picked from "
              f"{len(ESTIMATORS)} estimators on these same data, so its value and interval lean high; dwis is the "
              "search's ranker, fixed before.", ""] + target_lines(rows, mission, experiment)
    lines += ["", "## Comparison with the thesis", ""] + thesis_comparison(rows, mission, experiment)
    if mission != "foraging":
        lines.append("- The thesis's numbers are for foraging elites in ARGoS; this mission's bases are the project's "
                     "own (hard-coded in benchmarks/prediction_quality.py and found by its searches).")
    lines += ["", "## Figures", ""]
    captions = {"nse_boxplot.png": "NSE per target, per estimator and kind (log scale)",
                "p_k.png": "p_k(N) per estimator against the random, IS-visible and perfect rankings"}
    for name in figure_names:
        caption = captions.get(name, f"estimate vs measured, {name[len('scatter_'):-4]} targets")
        lines += [f"![{caption}]({name})", ""]
    lines += ["Data: [results.csv](results.csv), one row per (base, target, kind): measured mean, std and standard "
              "error over the runs; per estimator `<name>_pred`, `<name>_low`, `<name>_high` (bootstrap interval) "
              "and `<name>_ess`.", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path


def write_recording(path: Path, rows: list[dict], markdown: str, experiment: str) -> Path:
    """The report and its figures' data as a rerun recording (`viz.report`)."""
    import uuid

    from viz import close_recording, open_recording
    from viz.report import REPORT_APPLICATION_ID, record_report

    kinds = {k: [r for r in rows if r["kind"] == k] for k in kinds_of(rows)}
    scatters = {k: {e: (_col(sel, "measured_mean"), _col(sel, f"{e}_pred"), [r["base"] for r in sel])
                    for e in ESTIMATORS} for k, sel in kinds.items()}
    nse_medians = {k: {e: nse_median(sel, e) for e in ESTIMATORS} for k, sel in kinds.items()}
    curves = ({n: [c[0] for c in cells] for n, cells in p_k_table(rows).items()} if experiment == "local-search"
              else None)
    rec = open_recording(path, application_id=REPORT_APPLICATION_ID, name=path.parent.name,
                         recording_id=str(uuid.uuid5(uuid.NAMESPACE_URL, f"pfsm-report/{path.parent.name}")))
    record_report(rec, markdown=markdown, scatters=scatters, nse_medians=nse_medians, p_k=curves)
    close_recording(rec)
    return path


def _duration(seconds: float) -> str:
    return f"{seconds:.1f} s" if seconds < 120 else f"{seconds / 60:.1f} min" if seconds < 7200 else \
        f"{seconds / 3600:.2f} h"


def _nanmedian(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.median(x)) if x.size else math.nan


# ---------------------------------------------------------------------------------------------
# Command line


SESSIONS = "sessions.jsonl"  # beside a report: every session that built its runs, as the run directory logs them


def publish(out: Path, plan: dict, rows: list[dict], experiment: str, mission: str, scale_name: str, command: str,
            sessions: list[dict]) -> Path:
    """Figures, report.md and report.rrd in `out`, from the rows (what results.csv holds)."""
    names = figures(rows, out, experiment)
    report = write_report(out, plan, rows, experiment, mission, scale_name, command, sessions, names)
    write_recording(out / "report.rrd", rows, report.read_text(), experiment)
    return report


def report_from_csv(out: Path, experiment: str, mission: str, scale_name: str, command: str) -> Path:
    """Rebuild a published report from what it publishes: results.csv, plan.json and sessions.jsonl."""
    missing = [n for n in ("results.csv", "plan.json", SESSIONS) if not (out / n).exists()]
    if missing:
        raise PfsmError(f"{out} lacks {', '.join(missing)}: --from-csv rebuilds a report that a run published")
    plan = json.loads((out / "plan.json").read_text())
    asked = {"experiment": experiment, "mission": mission, "scale": asdict(SCALES[scale_name])}
    if {k: plan["config"][k] for k in asked} != asked:
        raise PfsmError(f"{out / 'plan.json'} is a {plan['config']['experiment']} experiment in "
                        f"{plan['config']['mission']}, not {experiment} in {mission} at {scale_name} scale")
    sessions = [json.loads(line) for line in (out / SESSIONS).read_text().splitlines() if line.strip()]
    report = publish(out, plan, read_csv(out / "results.csv"), experiment, mission, scale_name, command, sessions)
    print(f"report: {report}, rebuilt from {out / 'results.csv'} (no simulation)", file=sys.stderr)
    return report


def main(argv: Sequence[str] | None = None, simulate: Callable[[SimJob], Trace] | None = run_job) -> Path:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", choices=tuple(SCALES), default="tiny")
    ap.add_argument("--mission", choices=MISSIONS, default="foraging")
    ap.add_argument("--experiment", choices=EXPERIMENTS, default="prediction")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--bases", type=int, help="at most this many bases (default: 8 for prediction, 10 for local "
                                              "search; tiny: 2)")
    ap.add_argument("--report-only", action="store_true", help="rebuild the report from the stored runs; simulate "
                                                               "nothing")
    ap.add_argument("--simulate-only", action="store_true", help="simulate what is missing and log the session; "
                                                                 "estimate nothing (a later --report-only does)")
    ap.add_argument("--from-csv", action="store_true", help="rebuild the report, its figures and recording from its "
                                                            "committed results.csv, plan.json and sessions.jsonl "
                                                            "(no run directory needed: a fresh checkout can)")
    ap.add_argument("--runs-dir", type=Path, default=ROOT / "benchmarks/runs/thesis",
                    help="runs go to RUNS_DIR/<scale>/<mission>/")
    ap.add_argument("--search-records", type=Path, default=SEARCH_RECORDS,
                    help="the search benchmark's records of its searches (their best FSMs as bases)")
    ap.add_argument("--out", type=Path, help="report folder (default: docs/results/<experiment>-<mission> at full "
                                             "scale, under the run directory otherwise)")
    args = ap.parse_args(argv)
    warnings.filterwarnings("ignore", message="An input array is nearly constant")  # scipy, on near-ties
    scale = SCALES[args.scale]
    run_dir = args.runs_dir / args.scale / args.mission
    suffix = "" if args.scale == "full" else f"-{args.scale}"
    out = args.out or ((ROOT / "docs/results" if args.scale == "full" else run_dir / "results")
                       / f"{args.experiment}-{args.mission}{suffix}")
    command = shlex.join([".venv/bin/python", "benchmarks/thesis_experiments.py", *argv])
    if args.simulate_only and (args.report_only or args.from_csv):
        raise PfsmError("--simulate-only simulates and reports nothing: it cannot go with --report-only or --from-csv")
    if args.from_csv:
        return report_from_csv(out, args.experiment, args.mission, args.scale, command)
    plan, results, session = run_experiment(args.experiment, args.mission, scale, run_dir, workers=args.workers,
                                            seed=args.seed, simulate=None if args.report_only else simulate,
                                            max_bases=args.bases, search_records=args.search_records,
                                            published=out / "plan.json", estimate=not args.simulate_only)
    if not results and not args.simulate_only:
        raise PfsmError("no base with targets: nothing to report")
    session["command"] = command
    log = run_dir / f"sessions-{args.experiment}.jsonl"
    with open(log, "a") as fh:
        fh.write(json.dumps(session) + "\n")
    if args.simulate_only:
        print(f"simulated {session['simulated']} runs in {session['wall_s']:.0f} s; no report", file=sys.stderr)
        return log
    sessions = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    out.mkdir(parents=True, exist_ok=True)
    write_csv(rows_of(plan, results, scale.runs), out / "results.csv")
    rows = read_csv(out / "results.csv")  # the report uses what it publishes: --from-csv rebuilds it exactly
    (out / "plan.json").write_text(json.dumps(plan, indent=1) + "\n")  # bases and targets: the report is repeatable
    (out / SESSIONS).write_text("".join(json.dumps(x) + "\n" for x in sessions))  # the machine time, with them
    report = publish(out, plan, rows, args.experiment, args.mission, args.scale, command, sessions)
    print(f"report: {report} ({len(rows)} targets over {len(plan['bases'])} bases; this session simulated "
          f"{session['simulated']} runs in {session['wall_s']:.0f} s)", file=sys.stderr)
    return report


if __name__ == "__main__":
    try:
        main()
    except PfsmError as err:  # bad input: one line, exit code 2 (as the CLI)
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
