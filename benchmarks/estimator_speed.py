"""Speed of the estimators: score a 30-target neighbourhood of FSM 455 from 30 runs x 20 robots x 2500 steps.

Traces come from the synthetic world of `estimators._synthetic` (the estimators see only arrays, so
the cost is the same as for simulator or ARGoS traces of that size), in two reward regimes:
"sparse" (about 50 rewarded steps per run, like foraging) and "dense" (rewards at almost every
step, like the shelter mission: the worst case for the record-based estimators). Each timing is a
fresh `Neighbourhood` (so the per-behaviour work is included), the minimum of --repeat runs, on
one core (the process is pinned to one CPU and BLAS threads are set to 1).

    .venv/bin/python benchmarks/estimator_speed.py            # writes benchmarks/results/estimator_speed.txt
    .venv/bin/python benchmarks/estimator_speed.py --quick    # smaller sizes, prints only
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import datetime  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from estimators import Neighbourhood, list_estimators  # noqa: E402
from estimators._synthetic import SyntheticEnv, simulate_synthetic  # noqa: E402
from sim.fsm import FSM, Variant, parse_fsm, remove_state  # noqa: E402
from sim.trace import TraceSet  # noqa: E402


def mutants(fsm: FSM, count: int, rng: np.random.Generator) -> list[FSM]:
    """Parameter mutants: one transition's beta redrawn near its value, or its xi redrawn in 0..10."""
    out = []
    for _ in range(count):
        states = list(fsm.states)
        i = int(rng.integers(len(states)))
        while not states[i].transitions:
            i = int(rng.integers(len(states)))
        trs = list(states[i].transitions)
        j = int(rng.integers(len(trs)))
        tr = trs[j]
        p = float(rng.integers(0, 11)) if tr.w is not None else float(np.clip(tr.p + rng.normal(0, 0.15), 0, 1))
        trs[j] = dataclasses.replace(tr, p=round(p, 2))
        states[i] = dataclasses.replace(states[i], transitions=tuple(trs))
        out.append(FSM(tuple(states), fsm.id))
    return out


def neighbourhood(fsm: FSM, size: int = 30) -> list[FSM | Variant]:
    removals: list[FSM | Variant] = [remove_state(fsm, k) for k in range(fsm.n_states)]
    return [*mutants(fsm, size - len(removals), np.random.default_rng(0)), *removals]


def environment(regime: str) -> SyntheticEnv:
    if regime == "dense":
        return SyntheticEnv()
    reward = SyntheticEnv().reward * 0.04  # about 50 rewarded steps per 20-robot, 2500-step run
    return SyntheticEnv(reward=reward)


def timed(fsm: FSM, targets: list, traces: TraceSet, name: str, repeat: int, **options) -> tuple[float, float]:
    """(wall seconds, CPU seconds) of scoring the neighbourhood from scratch: minima over `repeat` runs.

    CPU time is reported too because the benchmark machine may be shared: contention inflates the
    wall time of a pinned process, much less its CPU time.
    """
    wall = cpu = np.inf
    for _ in range(repeat):
        start, start_cpu = time.perf_counter(), time.process_time()
        Neighbourhood(fsm, targets, traces).estimate(name, **options)
        wall = min(wall, time.perf_counter() - start)
        cpu = min(cpu, time.process_time() - start_cpu)
    return wall, cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes, print only")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "estimator_speed.txt")
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    runs, robots, steps = (6, 20, 500) if args.quick else (30, 20, 2500)
    fsm = parse_fsm((ROOT / "tests" / "data" / "chocolate_foraging_elites.txt").read_text().splitlines()[0])
    targets = neighbourhood(fsm)
    names = [d["name"] for d in list_estimators()]
    lines: list[str] = []

    def say(text: str = "") -> None:
        print(text, flush=True)
        lines.append(text)

    say("# pfsm estimator speed (benchmarks/estimator_speed.py)")
    say(f"date: {datetime.datetime.now().isoformat(timespec='seconds')}")
    say(f"machine: nproc={os.cpu_count()}, pinned to 1 core, {platform.processor() or platform.machine()}, "
        f"{platform.platform()}")
    say(f"python {platform.python_version()}, numpy {np.__version__}")
    say(f"neighbourhood: FSM 455 ({fsm.n_states} states), {len(targets)} targets "
        f"({len(targets) - fsm.n_states} parameter mutants + {fsm.n_states} state removals)")
    say(f"traces: {runs} runs x {robots} robots x {steps} steps, synthetic world; min of {args.repeat} repeats; "
        "fresh Neighbourhood each time")
    data = {}
    for regime in ("sparse", "dense"):
        traces = simulate_synthetic(fsm, runs=runs, robots=robots, steps=steps, seed=1, env=environment(regime))
        rewarded = float(np.mean((traces.reward > 0).sum(axis=1)))
        data[regime] = traces
        say()
        say(f"## {regime} rewards: mean score {traces.mean_score:.1f}, {rewarded:.0f} rewarded steps per run")
        say(f"{'estimator':<32} {'wall s':>8} {'CPU s':>8} {'CPU ms/target':>14}   (30 targets)")
        cases = [(name, {}) for name in names]
        cases += [(name, {"ci": True, "n_boot": 200}) for name in ("dwis", "cwpdis", "model", "mis", "dr", "wdr")]
        cases += [("pdis", {"window": 100}), ("dwis", {"likelihood": "seed"})]
        for name, options in cases:
            label = name + (" (" + ", ".join(f"{k}={v}" for k, v in options.items()) + ")" if options else "")
            wall, cpu = timed(fsm, targets, traces, name, args.repeat, **options)
            say(f"{label:<32} {wall:>8.3f} {cpu:>8.3f} {1000 * cpu / len(targets):>14.1f}")
    if args.quick:
        return
    growth = ["wis", "dwis", "ire", "pdis", "cwpdis", "dawis"]
    for regime in ("sparse", "dense"):
        say()
        say(f"## growth ({regime} rewards, 30 targets): CPU seconds, min of 2")
        say(f"{'runs x steps':<14}" + "".join(f"{n:>9}" for n in growth))
        for r, s in ((10, 2500), (30, 2500), (60, 2500), (30, 1000), (30, 5000)):
            traces = simulate_synthetic(fsm, runs=r, robots=robots, steps=s, seed=2, env=environment(regime))
            cells = "".join(f"{timed(fsm, targets, traces, n, 2)[1]:>9.3f}" for n in growth)
            say(f"{f'{r} x {s}':<14}{cells}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print(f"\nwritten to {args.out}")


if __name__ == "__main__":
    main()
