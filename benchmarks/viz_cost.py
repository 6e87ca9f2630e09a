"""What does a rerun recording cost? Recording a 2500-step, 20-robot run against simulating it.

Times (median of `--repeat`): simulating one run without poses and with poses, recording that run to
an .rrd file (`record_run` plus flush and footer, blueprint included), and the one-time import of
rerun. With `--search`, also a small search with and without the `SearchRecorder` (which replays
every accepted FSM once with poses). Output: benchmarks/results/viz_cost.txt.

    .venv/bin/python benchmarks/viz_cost.py [--repeat 3] [--search]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run from a checkout without relying on the editable install

from optimizer import SearchConfig, search  # noqa: E402
from sim import simulate  # noqa: E402

FSM = ("--nstates 3 --s0 0 --rwm0 20 --n0 2 --n0x0 0 --c0x0 0 --p0x0 0.8 --n0x1 1 --c0x1 5 --p0x1 0.02 "
       "--s1 2 --n1 1 --n1x0 0 --c1x0 2 --p1x0 0.9 --s2 4 --att2 3 --n2 1 --n2x0 0 --c2x0 5 --p2x0 0.05")
MISSION, STEPS, ROBOTS, SEED = "foraging", 2500, 20, 1


def timed(fn, repeat: int) -> tuple[float, object]:
    times, result = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--search", action="store_true", help="also time a small search with and without recording")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "viz_cost.txt")
    args = parser.parse_args()

    t0 = time.perf_counter()
    import rerun  # noqa: F401  (the one-time import, paid only when recording)

    import viz

    t_import = time.perf_counter() - t0
    sim_repeat = max(1, args.repeat - 1)
    simulate(FSM, MISSION, SEED, steps=200, robots=ROBOTS)  # warm-up, so the first timed run is not penalised
    t_plain, _ = timed(lambda: simulate(FSM, MISSION, SEED, steps=STEPS, robots=ROBOTS), sim_repeat)
    t_poses, run = timed(lambda: simulate(FSM, MISSION, SEED, steps=STEPS, robots=ROBOTS, record_poses=True),
                         sim_repeat)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "run.rrd"

        def record() -> None:
            rec = viz.open_recording(path)
            rec.send_blueprint(viz.run_blueprint())
            viz.record_run(rec, FSM, MISSION, run)
            viz.close_recording(rec)

        record()  # warm-up: first use of pyarrow compute etc.
        t_record, _ = timed(record, args.repeat)
        size = path.stat().st_size

    lines = [
        f"viz cost: recording one run vs simulating it ({MISSION}, {STEPS} steps, {ROBOTS} robots, "
        f"3-state FSM, seed {SEED})",
        f"machine: {platform.machine()}, {os.cpu_count()} CPUs (shared), python {platform.python_version()}, "
        f"rerun-sdk {rerun.__version__}; medians of {args.repeat} (simulation: {sim_repeat})",
        "",
        f"simulate, no poses              {t_plain:8.3f} s",
        f"simulate, record_poses=True     {t_poses:8.3f} s   ({100 * (t_poses / t_plain - 1):+.1f} %)",
        f"record_run + flush to .rrd      {t_record:8.3f} s   ({100 * t_record / t_poses:.1f} % of the simulation; "
        f"file {size / 1e6:.2f} MB)",
        f"import rerun + viz (once)       {t_import:8.3f} s",
    ]
    if args.search:
        cfg = SearchConfig(mission=MISSION, budget=30, runs=5, steps=400, robots=ROBOTS, neighbours=10, top_k=2,
                           seed=2, estimator="dwis", population=4, test_runs=0)
        plain_times, recorded_times, inside = [], [], []
        with tempfile.TemporaryDirectory() as tmp:
            search(SearchConfig(mission=MISSION, budget=6, runs=2, steps=50, robots=5, neighbours=3, population=2,
                                test_runs=0), Path(tmp) / "w")
            for k in range(args.repeat):  # alternate, so load changes on a shared host hit both alike
                t1 = time.perf_counter()
                plain = search(cfg, Path(tmp) / f"plain{k}")
                plain_times.append(time.perf_counter() - t1)
                rec = viz.open_recording(Path(tmp) / f"search{k}.rrd")
                recorder = viz.SearchRecorder(rec)
                spent = [0.0]

                def listener(event: dict, recorder: viz.SearchRecorder = recorder, spent: list = spent) -> None:
                    t = time.perf_counter()
                    recorder(event)
                    spent[0] += time.perf_counter() - t

                t1 = time.perf_counter()
                recorded = search(cfg, Path(tmp) / f"rec{k}", on_event=listener)
                viz.close_recording(rec)
                recorded_times.append(time.perf_counter() - t1)
                inside.append(spent[0])
                assert plain == recorded, "recording changed the search"
        t_s0, t_s1 = statistics.median(plain_times), statistics.median(recorded_times)
        lines += [
            "",
            f"search (budget {cfg.budget}, {cfg.runs} runs x {cfg.steps} steps, top-k {cfg.top_k}): "
            f"{plain.accepted} accepted, {len(recorder.replays)} replays (one extra run each)",
            f"  without recording             {t_s0:8.3f} s",
            f"  with SearchRecorder           {t_s1:8.3f} s   ({100 * (t_s1 / t_s0 - 1):+.1f} %; same result)",
            f"  of which inside the recorder  {statistics.median(inside):8.3f} s   (replays included; the rest of "
            "the difference is timing noise of the shared host)",
        ]
    text = "\n".join(lines) + "\n"
    print(text, end="")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)


if __name__ == "__main__":
    main()
