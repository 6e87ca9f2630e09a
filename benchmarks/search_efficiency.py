"""How many simulations does ranking save? Best measured score against simulation runs spent.

For each mission, each ranker (estimators and the `random` / `all` baselines) and several seeds,
run the local search from the same initial FSM and print the best measured mean score reached
after every measured FSM, then a summary: the final best score per ranker and the runs each
ranker needed to reach the final score of `all`. Results go to benchmarks/results/.

    .venv/bin/python benchmarks/search_efficiency.py                # small scale (minutes)
    .venv/bin/python benchmarks/search_efficiency.py --full         # thesis scale (hours)
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from optimizer.search import SearchConfig, search

SCALES = {
    "small": dict(budget=60, runs=5, steps=400, robots=20, neighbours=20, top_k=3, seeds=2),
    "full": dict(budget=300, runs=30, steps=2500, robots=20, neighbours=30, top_k=3, seeds=5),
}
INITIAL = {  # a fixed start per mission: a plain random walk, so every ranker starts equal
    "aggregation": "--nstates 1 --s0 0 --rwm0 50",
    "foraging": "--nstates 1 --s0 0 --rwm0 50",
    "shelter": "--nstates 1 --s0 0 --rwm0 50",
}


def curve(out: Path) -> list[tuple[int, float]]:
    """(budget used, best measured mean so far) after each charged measurement."""
    best, points = -np.inf, []
    for line in (out / "events.jsonl").read_text().splitlines():
        e = json.loads(line)
        if e["event"] == "measure" and e["charged_runs"]:
            best = max(best, e["mean"])
            points.append((e["budget_used"], best))
    return points


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--full", action="store_true", help="thesis scale (30 runs x 2500 steps, budget 300)")
    parser.add_argument("--missions", nargs="+", default=list(INITIAL))
    parser.add_argument("--rankers", nargs="+", default=["dwis", "random", "all"])
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    scale = SCALES["full" if args.full else "small"]
    lines = [f"# search_efficiency.py {'--full' if args.full else '(small scale)'} on {time.strftime('%Y-%m-%d')}, "
             f"python {platform.python_version()}, {args.workers} workers",
             f"# scale: {json.dumps(scale)}"]
    print("\n".join(lines), flush=True)
    summary = {}
    with ProcessPoolExecutor(args.workers) as pool, tempfile.TemporaryDirectory() as tmp:
        for mission in args.missions:
            for ranker in args.rankers:
                finals = []
                for seed in range(scale["seeds"]):
                    config = SearchConfig(mission=mission, estimator=ranker, seed=seed, initial=INITIAL[mission],
                                          **{k: v for k, v in scale.items() if k != "seeds"})
                    out = Path(tmp) / f"{mission}-{ranker}-{seed}"
                    started = time.perf_counter()
                    result = search(config, out, executor=pool)
                    points = curve(out)
                    finals.append(result.best_mean)
                    line = (f"{mission:12s} {ranker:8s} seed {seed}: best {result.best_mean:8.4g} after "
                            f"{result.budget_used} runs ({time.perf_counter() - started:6.1f} s); curve "
                            + " ".join(f"{u}:{b:.4g}" for u, b in points))
                    print(line, flush=True)
                    lines.append(line)
                summary[(mission, ranker)] = finals
    lines.append("# summary: mean (std) of the final best measured score over seeds")
    for (mission, ranker), finals in summary.items():
        lines.append(f"{mission:12s} {ranker:8s} {np.mean(finals):8.4g} ({np.std(finals):.3g})")
    print("\n".join(lines[-len(summary) - 1:]))
    results = Path(__file__).parent / "results"
    results.mkdir(exist_ok=True)
    name = "search_efficiency_full.txt" if args.full else "search_efficiency.txt"
    (results / name).write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    sys.exit(main())
