"""Prediction quality of the estimators on our simulator: which estimator to trust for which mutation.

For each mission, a few base FSMs; R runs of each base's traces; for each base and each kind of
target (params-mild, params-drastic, removal, random, behaviour; `optimizer.experiments.make_targets`)
every target is measured with the same R seeds (common random numbers) and predicted by every
estimator from the base's traces (`optimizer.experiments.prediction_experiment`). Reported per
mission, base, kind and estimator: NSE (the thesis's (J - P)^2 / J), Pearson, Spearman, whether the
top 3 by prediction hold the best measured target, and CPU milliseconds per target; then a summary
over all bases: mean Spearman, top-3 hit rate and NSE relative to `naive` per kind.

Bases. Foraging: reference elites of AutoMoDe-Chocolate (tests/data/chocolate_foraging_elites.txt).
Aggregation and shelter: the best FSMs of short local searches in our simulator (`pfsm search`, 10
runs x 1200 steps, budget 300-400 runs; commands in AGGREGATION / SHELTER below), hard-coded here.

    .venv/bin/python benchmarks/prediction_quality.py          # small: writes benchmarks/results/prediction_quality.txt
    .venv/bin/python benchmarks/prediction_quality.py --full   # thesis scale: 30 runs x 2500 steps (hours)
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from concurrent.futures import ProcessPoolExecutor  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from optimizer.experiments import PredictionResult, prediction_experiment  # noqa: E402
from sim import derive_seeds, run_many  # noqa: E402
from sim.fsm import parse_fsm  # noqa: E402

KINDS = ("params-mild", "params-drastic", "removal", "random", "behaviour")

ELITES = {line.split()[1]: line for line in (ROOT / "tests/data/chocolate_foraging_elites.txt").read_text().splitlines()
          if line.strip()}
# pfsm search --mission aggregation --budget 300 --runs 10 --steps 1200 --seed 14 --initial
#   "--nstates 2 --s0 4 --att0 5 --n0 1 --n0x0 0 --c0x0 0 --p0x0 0.5 --s1 1 --n1 1 --n1x0 0 --c1x0 1 --p1x0 0.05"
# (the initial FSM: attraction, stop on a spot, leave on gray; a search from a random design found only a
# transition-less 1-state FSM, useless here); measured mean 0.41
AGGREGATION = ("--nstates 2 --s0 4 --att0 5 --n0 1 --n0x0 0 --c0x0 0 --p0x0 0.41 --s1 4 --att1 2.34 --n1 1 --n1x0 0 "
               "--c1x0 1 --p1x0 0.05")
# pfsm search --mission shelter --budget 400 --runs 10 --steps 1200 --seed 12 (from a random design); mean 868
SHELTER = ("--nstates 4 --s0 3 --n0 4 --n0x0 1 --c0x0 0 --p0x0 0.18 --n0x1 0 --c0x1 3 --p0x1 4 --w0x1 4.61 "
           "--n0x2 1 --c0x2 4 --p0x2 7 --w0x2 17.93 --n0x3 0 --c0x3 1 --p0x3 0 --s1 5 --rep1 3.65 --n1 3 --n1x0 1 "
           "--c1x0 2 --p1x0 0.26 --n1x1 0 --c1x1 2 --p1x1 0.45 --n1x2 2 --c1x2 0 --p1x2 0.37 --s2 2 --n2 3 --n2x0 1 "
           "--c2x0 1 --p2x0 0.45 --n2x1 0 --c2x1 4 --p2x1 7 --w2x1 18.93 --n2x2 2 --c2x2 0 --p2x2 0.72 --s3 3 --n3 1 "
           "--n3x0 0 --c3x0 1 --p3x0 0.62")

SMALL_BASES = {"foraging": ["1383"], "aggregation": ["search"], "shelter": ["search"]}
FULL_BASES = {"foraging": ["455", "947", "1383", "1225"], "aggregation": ["search"], "shelter": ["search"]}

PLAIN = {"entry_age": ""}  # the model family as these results were computed (its entry age came later)
ESTIMATORS: list[tuple[str, str, dict]] = [
    ("naive", "naive", {}),
    ("dwis", "dwis", {}),
    ("ire", "ire", {}),
    ("cwpdis", "cwpdis", {}),
    ("cwpdis w=50", "cwpdis", {"window": 50}),
    ("dawis", "dawis", {}),
    ("mis", "mis", {}),
    ("mis tail=10", "mis", {"tail": 10}),
    ("model", "model", PLAIN),
    ("model nomem", "model", {**PLAIN, "memory": False}),
    ("dr", "dr", PLAIN),
    ("dr w=50", "dr", {**PLAIN, "window": 50}),
    ("wdr", "wdr", PLAIN),
    ("wdr w=50", "wdr", {**PLAIN, "window": 50}),
]


def base_fsm(mission: str, name: str) -> str:
    if mission == "foraging":
        return ELITES[name]
    return {"aggregation": AGGREGATION, "shelter": SHELTER}[mission]


def nanmean(values: list[float]) -> float:
    """Mean of the finite values (nan if there is none, without numpy's warning)."""
    finite = [v for v in values if v is not None and np.isfinite(v)]
    return float(np.mean(finite)) if finite else math.nan


def signal_to_noise(result: PredictionResult) -> float:
    """Spread of the measured means over the targets (std) / their typical standard error.

    Below ~1 the targets' true differences are within the measurement noise: no estimator can rank
    them reliably against these measurements, and the correlations of that case are mostly noise.
    """
    se = np.asarray(result.measured_se, dtype=float)
    noise = float(np.sqrt(np.nanmean(se ** 2))) if se.size and np.isfinite(se).any() else math.nan
    spread = float(np.std(result.measured, ddof=1)) if len(result.measured) > 1 else 0.0
    return spread / noise if noise > 0 else (math.inf if spread > 0 else 0.0)


def fmt(x: float, width: int = 8, digits: int = 3) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "nan".rjust(width)
    return f"{x:{width}.{digits}g}"


def table(result: PredictionResult) -> list[str]:
    J = np.asarray(result.measured)
    lines = [f"### {result.kind}: {len(J)} targets, measured {J.min():.4g}..{J.max():.4g} "
             f"(base {result.base_mean:.4g}), signal/noise {signal_to_noise(result):.2g}",
             f"{'estimator':<14}{'NSE':>10}{'Pearson':>9}{'Spearman':>9}{'top-3':>6}{'ms/target':>11}"]
    for s in result.scores:
        lines.append(f"{s.estimator:<14}{fmt(s.nse, 10)}{fmt(s.pearson, 9, 2)}{fmt(s.spearman, 9, 2)}"
                     f"{'yes' if s.top3_hit else 'no':>6}{1000 * s.seconds_per_target:11.1f}")
    return lines


def summary(results: list[PredictionResult]) -> list[str]:
    """Per kind, over every base: mean Spearman, top-3 hit rate, mean NSE / NSE(naive)."""
    names = [s.estimator for s in results[0].scores]
    snr = {k: [signal_to_noise(r) for r in results if r.kind == k] for k in KINDS}
    lines = ["## summary over all bases (mean Spearman | top-3 hit rate | mean NSE / NSE of naive)",
             "signal/noise per base (spread of the measured means / their standard error; < ~1: ranking is noise): "
             + "; ".join(f"{k} " + ", ".join(f"{x:.2g}" for x in v) for k, v in snr.items()),
             f"{'estimator':<14}" + "".join(f"{k:>24}" for k in KINDS) + f"{'all kinds':>24}{'ms/target':>11}"]
    for n in names:
        row = f"{n:<14}"
        every: list[tuple[float, float, float]] = []
        ms = []
        for kind in KINDS + (None,):
            cells = []
            for r in results:
                if kind is not None and r.kind != kind:
                    continue
                s = next(x for x in r.scores if x.estimator == n)
                ref = next(x for x in r.scores if x.estimator == "naive").nse
                cells.append((s.spearman, float(s.top3_hit), s.nse / ref if ref > 0 else math.nan))
                if kind is not None:
                    ms.append(s.seconds_per_target)
            if kind is not None:
                every += cells
            use = cells if kind is not None else every
            sp, hit, rel = (nanmean([c[i] for c in use]) for i in range(3))
            row += f"{fmt(sp, 8, 2)} |{fmt(hit, 5, 2)} |{fmt(rel, 6, 2)}"
        lines.append(row + f"{1000 * np.mean(ms):11.1f}")
    lines.append("(Spearman over the targets of one base and kind, averaged over bases; nan where the measured or "
                 "predicted values are all equal, e.g. naive)")
    return lines


def per_mission(results: list[PredictionResult]) -> list[str]:
    names = [s.estimator for s in results[0].scores]
    missions = list(dict.fromkeys(r.mission for r in results))
    lines = ["## per mission, all kinds (mean Spearman | top-3 hit rate)",
             f"{'estimator':<14}" + "".join(f"{m:>18}" for m in missions)]
    for n in names:
        row = f"{n:<14}"
        for m in missions:
            sc = [next(x for x in r.scores if x.estimator == n) for r in results if r.mission == m]
            sp, hit = nanmean([s.spearman for s in sc]), nanmean([float(s.top3_hit) for s in sc])
            row += f"{fmt(sp, 9, 2)} |{fmt(hit, 5, 2)} "
        lines.append(row)
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true", help="thesis scale: 30 runs x 2500 steps, 20 targets per kind")
    ap.add_argument("--runs", type=int)
    ap.add_argument("--steps", type=int)
    ap.add_argument("--targets", type=int, help="targets per kind (removal: every single-state removal)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--missions", default="foraging,aggregation,shelter")
    ap.add_argument("--foraging", help="comma-separated elite IDs for the foraging bases (default: by scale)")
    ap.add_argument("--out", type=Path, help="results file (default benchmarks/results/prediction_quality[_full].txt)")
    args = ap.parse_args()
    runs = args.runs or (30 if args.full else 10)
    steps = args.steps or (2500 if args.full else 800)
    count = args.targets or (20 if args.full else 8)
    bases = dict(FULL_BASES if args.full else SMALL_BASES)
    if args.foraging:
        bases["foraging"] = args.foraging.split(",")
    out = args.out or ROOT / "benchmarks/results" / ("prediction_quality_full.txt" if args.full else
                                                   "prediction_quality.txt")
    custom = args.runs or args.steps or args.targets or args.foraging
    scale = ("full" if args.full else "small") + (" (custom)" if custom else "")
    started = time.time()
    results: list[PredictionResult] = []
    lines: list[str] = []
    with ProcessPoolExecutor(args.workers) as pool:
        for mission in args.missions.split(","):
            for name in bases[mission]:
                fsm = parse_fsm(base_fsm(mission, name))
                seeds = derive_seeds(args.seed, runs)
                base_traces = run_many(fsm, mission, seeds, steps=steps, executor=pool)
                lines += ["", f"## {mission}, base {name} (mean {base_traces.mean_score:.4g} over {runs} runs)",
                          base_fsm(mission, name)]
                for kind in KINDS:
                    t0 = time.time()
                    try:
                        result = prediction_experiment(fsm, mission, kind=kind, count=count, estimators=ESTIMATORS,
                                                       runs=runs, seed=args.seed, steps=steps, executor=pool,
                                                       base_traces=base_traces)
                    except Exception as exc:  # e.g. no target of this kind for this base
                        lines += [f"### {kind}: skipped ({exc})"]
                        continue
                    results.append(result)
                    lines += table(result)
                    print(f"{mission} {name} {kind}: {len(result.targets)} targets, {time.time() - t0:.0f} s",
                          file=sys.stderr, flush=True)
    header = [
        "# pfsm prediction quality (benchmarks/prediction_quality.py)",
        f"date: {datetime.datetime.now().isoformat(timespec='seconds')}",
        f"machine: nproc={os.cpu_count()}, {platform.machine()}, {platform.platform()}",
        f"python {platform.python_version()}, numpy {np.__version__}; {args.workers} worker processes",
        f"scale: {scale}: {runs} runs x 20 robots x {steps} steps per FSM (base and every "
        f"target, common seeds), up to {count} targets per kind, seed {args.seed}; wall {time.time() - started:.0f} s",
        "bases: " + "; ".join(f"{m} {', '.join(b)}" for m, b in bases.items() if m in args.missions.split(",")),
        "estimators at their defaults unless named with an option; ms/target: wall time on a fresh Neighbourhood",
        "",
    ]
    text = "\n".join(header + summary(results) + [""] + per_mission(results) + lines) + "\n"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    out.with_suffix(".json").write_text(json.dumps([dataclasses.asdict(r) for r in results], indent=1))
    print(text)


if __name__ == "__main__":
    main()
