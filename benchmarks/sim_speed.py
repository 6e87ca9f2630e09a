"""Simulator speed: seconds per run (traces included) for each mission, and scaling with the swarm size.

Usage: python benchmarks/sim_speed.py [--repeats 5] [--steps 2500] [--profile] [--out FILE]

The reference: ARGoS3 + AutoMoDe takes about 0.6 s of one core for a 20-robot 2500-step foraging
run; 1.5 s is the least acceptable. Each number is the median of `--repeats` runs with different
seeds, timed around `sim.simulate` (which builds the world, runs, and returns the trace). The
one-time numba compile (or cache load) is measured separately, in a fresh process.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

FSMS = {
    "exploration (1 state)": "--nstates 1 --s0 0 --rwm0 50",
    "FSM 455 (5 states)": (
        "--nstates 5 --s0 4 --att0 4.47 --n0 3 --n0x0 2 --c0x0 1 --p0x0 0.37 --n0x1 0 --c0x1 1 --p0x1 0.83 "
        "--n0x2 0 --c0x2 0 --p0x2 0.6 --s1 0 --rwm1 10 --n1 3 --n1x0 3 --c1x0 1 --p1x0 0.75 --n1x1 0 "
        "--c1x1 2 --p1x1 0.34 --n1x2 1 --c1x2 3 --p1x2 8 --w1x2 18.5 --s2 5 --rep2 1.34 --n2 1 --n2x0 1 "
        "--c2x0 4 --p2x0 4 --w2x0 12.36 --s3 1 --n3 3 --n3x0 0 --c3x0 5 --p3x0 0.86 --n3x1 0 --c3x1 5 "
        "--p3x1 0.37 --n3x2 3 --c3x2 2 --p3x2 0.85 --s4 0 --rwm4 81 --n4 1 --n4x0 1 --c4x0 4 --p4x0 4 "
        "--w4x0 15.72"
    ),
}


def _timed(fsm: str, mission: str, seed: int, steps: int, robots: int) -> tuple[float, float]:
    """(CPU seconds of this process, wall seconds) for one run."""
    from sim import simulate

    c0, w0 = time.process_time(), time.perf_counter()
    simulate(fsm, mission, seed, steps=steps, robots=robots)
    return time.process_time() - c0, time.perf_counter() - w0


def _measure(fsm: str, mission: str, steps: int, robots: int, repeats: int) -> dict[str, float]:
    cpu, wall = zip(*(_timed(fsm, mission, 100 + k, steps, robots) for k in range(repeats)), strict=True)
    return {"cpu": statistics.median(cpu), "cpu_min": min(cpu), "wall": statistics.median(wall)}


def _cold_start() -> float:
    """Seconds for a fresh process to import the simulator and run 1 step (numba cache load or compile)."""
    code = ("import time; t0 = time.perf_counter(); from sim import simulate; "
            "simulate('--nstates 1 --s0 0 --rwm0 50', 'foraging', 0, steps=1); print(time.perf_counter() - t0)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=Path(__file__).resolve().parents[1])
    return float(out.stdout.strip().splitlines()[-1])


def _profile(say, steps: int) -> None:
    """cProfile of one 20-robot FSM 455 foraging run: the functions with the most own time."""
    import cProfile
    import io
    import pstats

    from sim import simulate

    prof = cProfile.Profile()
    prof.enable()
    simulate(FSMS["FSM 455 (5 states)"], "foraging", 1, steps=steps)
    prof.disable()
    stream = io.StringIO()
    stats = pstats.Stats(prof, stream=stream)
    total = sum(v[2] for v in stats.stats.values())  # own time of every function
    say(f"cProfile, FSM 455 foraging, {steps} steps: {total:.3f} s of own time (profiler overhead included)")
    rows = sorted(stats.stats.items(), key=lambda kv: kv[1][2], reverse=True)[:12]
    for (file, line, func), (_, ncalls, tottime, _, _) in rows:
        where = f"{Path(file).name}:{line}({func})" if file != "~" else func
        say(f"  {tottime / steps * 1e6:7.1f} us/step {100 * tottime / total:5.1f} %  {ncalls:7d} calls  {where}")


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "cpu ?"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--steps", type=int, default=2500)
    parser.add_argument("--out", type=Path, default=None, help="also write the report to this file")
    parser.add_argument("--profile", action="store_true", help="add a cProfile of one foraging run")
    args = parser.parse_args()
    lines: list[str] = []

    def say(text: str = "") -> None:
        print(text, flush=True)
        lines.append(text)

    import numba
    import numpy
    import pymunk

    say(f"# pfsm simulator speed, {datetime.date.today().isoformat()}")
    say(f"# machine: {platform.machine()}, nproc {os.cpu_count()}, {_cpu_model()}; "
        f"python {platform.python_version()}, numpy {numpy.__version__}, pymunk {pymunk.version}, "
        f"numba {numba.__version__}")
    say(f"# {args.steps} steps, median of {args.repeats} seeds, one process, traces included")
    say("# load average at start (1, 5, 15 min): " + ", ".join(f"{v:.2f}" for v in os.getloadavg())
        + " (the machine may be shared: compare with nproc)")
    say(f"cold start (fresh process: import + numba cache + 1 step): {_cold_start():.2f} s")
    _timed(FSMS["exploration (1 state)"], "foraging", 0, 10, 20)  # warm up this process
    say()
    say("20 robots, seconds per run: CPU median (min) and wall median; robot-steps per CPU second")
    for label, fsm in FSMS.items():
        for mission in ("aggregation", "foraging", "shelter"):
            m = _measure(fsm, mission, args.steps, 20, args.repeats)
            say(f"  {label:24s} {mission:12s} cpu {m['cpu']:6.3f} s ({m['cpu_min']:.3f})  wall {m['wall']:6.3f} s"
                f"  {20 * args.steps / m['cpu']:9,.0f} robot-steps/s")
    say()
    say("scaling, foraging, FSM 455: CPU seconds per run (median), per robot-step")
    for robots in (10, 20, 40, 80):
        m = _measure(FSMS["FSM 455 (5 states)"], "foraging", args.steps, robots, max(1, args.repeats // 2))
        say(f"  {robots:3d} robots  cpu {m['cpu']:7.3f} s  wall {m['wall']:7.3f} s"
            f"  ({m['cpu'] / (robots * args.steps) * 1e6:5.2f} us CPU per robot-step)")
    if args.profile:
        say()
        _profile(say, args.steps)
    say()
    say("reference: ARGoS3 + AutoMoDe ~0.6 s per 20-robot 2500-step foraging run (one core); bar 1.5 s")
    say("# load average at end: " + ", ".join(f"{v:.2f}" for v in os.getloadavg()))
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
