"""Memory and disk of a long search: resident memory and run-directory size against runs spent.

A long search (5,000 to 20,000 runs) must not grow with the runs: only the current FSM's traces
stay in memory, and only FSMs that may still become current keep their traces on disk (every
run keeps its score in scores.jsonl). This samples both every 500 runs of one search.

    .venv/bin/python benchmarks/search_memory.py                  # 5,000 runs of 200 steps (~10 minutes)
    .venv/bin/python benchmarks/search_memory.py --budget 20000   # longer
"""

from __future__ import annotations

import argparse
import platform
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from optimizer import SearchConfig, search


def rss_mib() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def disk_mib(root: Path) -> float:
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file()) / 2**20


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--budget", type=int, default=5000)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    config = SearchConfig(mission="foraging", budget=args.budget, runs=10, steps=args.steps, robots=20, seed=1,
                          test_runs=0)
    lines = [f"# search_memory.py --budget {args.budget} --steps {args.steps} on {time.strftime('%Y-%m-%d')}, "
             f"python {platform.python_version()}, {args.workers} workers; foraging, 20 robots, --runs 10, "
             "other options the defaults",
             "# runs spent, resident memory of the search process (MiB), run directory size (MiB), "
             "files in it, seconds"]
    samples: list[tuple[int, float, float, int, float]] = []
    started = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp, ProcessPoolExecutor(args.workers) as pool:
        out = Path(tmp) / "search"
        next_sample = [0]

        def listener(event: dict) -> None:
            used = event.get("budget_used")
            if used is not None and used >= next_sample[0]:
                next_sample[0] += 500
                files = sum(1 for p in out.rglob("*") if p.is_file())
                samples.append((used, rss_mib(), disk_mib(out), files, time.perf_counter() - started))
                print(f"{used:6d} runs: {samples[-1][1]:7.1f} MiB resident, {samples[-1][2]:7.1f} MiB on disk, "
                      f"{files} files", flush=True)

        result = search(config, out, executor=pool, on_event=listener)
        samples.append((result.budget_used, rss_mib(), disk_mib(out), sum(1 for p in out.rglob("*") if p.is_file()),
                        time.perf_counter() - started))
    lines += [f"{u:6d} {r:8.1f} {d:8.1f} {f:6d} {s:8.0f}" for u, r, d, f, s in samples]
    lines.append(f"# {result.iterations} iterations, best search-seed mean {result.best_mean:.4g}")
    text = "\n".join(lines) + "\n"
    print(text)
    (Path(__file__).parent / "results" / "search_memory.txt").write_text(text)


if __name__ == "__main__":
    sys.exit(main())
