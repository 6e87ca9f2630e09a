"""Where does a whole search spend its time? cProfile of one serial search, by part of the code.

A search is more than its simulations: ranking a neighbourhood (the estimators), the replay checks,
storing runs and traces, the event log, drawing mutants. This profiles one search in one process
(workers=1, so every part runs under the profiler; a pool would add IPC, measured apart below) and
sums each function's own time into the part its file belongs to.

    .venv/bin/python benchmarks/search_profile.py                        # foraging from scratch, 300 runs
    .venv/bin/python benchmarks/search_profile.py --mission aac --budget 500
"""

from __future__ import annotations

import argparse
import cProfile
import platform
import pstats
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from optimizer import SearchConfig, search  # noqa: E402
from sim.version import SIMULATOR_VERSION  # noqa: E402

#: part -> substrings of a profiled function's file (or its name, for built-ins); the first match wins
PARTS = (
    ("physics (pymunk + driving)", ("cpSpaceStep", "physics.py", "pymunk", "drive")),
    ("sensing (numba kernel)", ("_kernels.py", "sensors.py")),
    ("controller (FSM step, behaviours)", ("behaviours.py", "sim/fsm.py", "controller")),
    ("mission objective", ("sim/missions",)),
    ("simulation loop, traces", ("engine.py", "sim/trace.py", "runner.py")),
    ("estimators (ranking)", ("estimators/",)),
    ("evidence and replay checks", ("optimizer/evidence.py", "sim/replay.py")),
    ("mutations", ("optimizer/mutations.py",)),
    ("run store (scores, .npz)", ("run_store.py", "zipfile", "npyio", "format.py")),
    ("event log", ("event_log.py", "json")),
    ("search loop, racing", ("optimizer/loop.py", "optimizer/racing.py", "optimizer/ranking.py", "measurer.py")),
)


def part_of(filename: str, function: str) -> str:
    text = f"{filename}:{function}"
    return next((name for name, keys in PARTS if any(k in text for k in keys)), "other (numpy, scipy, Python)")


def profile(config: SearchConfig) -> tuple[dict[str, float], float, int]:
    with tempfile.TemporaryDirectory() as tmp:
        profiler = cProfile.Profile()
        start = time.process_time()
        profiler.enable()
        result = search(config, Path(tmp) / "s")
        profiler.disable()
        cpu = time.process_time() - start
    parts: dict[str, float] = {}
    for (filename, _, function), row in pstats.Stats(profiler).stats.items():
        parts[part_of(filename, function)] = parts.get(part_of(filename, function), 0.0) + row[2]  # own time
    return parts, cpu, result.budget_used + result.test_runs_used


def pool_cpu(config: SearchConfig) -> tuple[float, float]:
    """Wall and this process's CPU for the same search on a pool of 2: the parent's CPU is what ranking,
    bookkeeping and IPC cost it while the workers simulate."""
    with tempfile.TemporaryDirectory() as tmp, ProcessPoolExecutor(2) as pool:
        wall, cpu = time.perf_counter(), time.process_time()
        search(config, Path(tmp) / "s", executor=pool)
        return time.perf_counter() - wall, time.process_time() - cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--mission", default="foraging")
    parser.add_argument("--budget", type=int, default=300)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    config = SearchConfig(mission=args.mission, budget=args.budget, seed=args.seed, test_runs=10)
    parts, cpu, runs = profile(config)
    wall, parent = pool_cpu(config)
    total = sum(parts.values())
    lines = [f"# one serial search under cProfile, {args.mission} from scratch, budget {args.budget} (+10 test runs), "
             f"seed {args.seed}; simulator version {SIMULATOR_VERSION}; {time.strftime('%Y-%m-%d')}, "
             f"python {platform.python_version()}, {platform.machine()}",
             f"# command: .venv/bin/python benchmarks/search_profile.py --mission {args.mission} "
             f"--budget {args.budget}",
             f"# load average at the end: {_load()} (other jobs on the machine slow every part alike; the shares hold)",
             f"{runs} runs simulated, {cpu:.1f} s CPU under the profiler ({cpu / runs:.3f} s per run)",
             "part                                   own time s   share"]
    for name, seconds in sorted(parts.items(), key=lambda kv: -kv[1]):
        lines.append(f"{name:38s} {seconds:10.1f}  {100 * seconds / total:5.1f} %")
    lines.append(f"\nthe same search on a pool of 2 workers: {wall:.1f} s wall; the parent process used {parent:.1f} s "
                 f"CPU ({100 * parent / max(wall, 1e-9):.0f} % of one core): ranking, bookkeeping, IPC")
    text = "\n".join(lines) + "\n"
    print(text)
    (HERE / "results" / f"search_profile_{args.mission}.txt").write_text(text)


def _load() -> str:
    path = Path("/proc/loadavg")
    return path.read_text().split()[0] if path.exists() else "?"


if __name__ == "__main__":
    main()
