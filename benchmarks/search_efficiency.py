"""How many simulations does ranking save? Best measured score against simulation runs spent.

For each mission, each ranker (estimators and the `random` / `all` baselines) and several seeds,
run the local search from the same initial FSM and print the best measured mean score reached
after every measured FSM, then a summary: the final best score per ranker and the runs each
ranker needed to reach the final score of `all`. Results go to benchmarks/results/.

    .venv/bin/python benchmarks/search_efficiency.py                  # small scale (~1 minute)
    .venv/bin/python benchmarks/search_efficiency.py --scale medium   # 1200-step runs (~15 minutes)
    .venv/bin/python benchmarks/search_efficiency.py --scale full     # thesis scale (hours)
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
    "medium": dict(budget=150, runs=10, steps=1200, robots=20, neighbours=20, top_k=3, seeds=3),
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
    parser.add_argument("--scale", choices=sorted(SCALES), default="small",
                        help="full: the thesis scale (30 runs x 2500 steps, budget 300)")
    parser.add_argument("--missions", nargs="+", default=list(INITIAL))
    parser.add_argument("--rankers", nargs="+", default=["dwis", "random", "all"])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--mix", default="all", help="mutation operator mix (thesis-params: the thesis's variation)")
    parser.add_argument("--initial", help="initial FSM for every mission (default: a random walk)")
    parser.add_argument("--tag", default="", help="suffix of the results file name")
    args = parser.parse_args()
    scale = SCALES[args.scale]
    lines = [f"# search_efficiency.py --scale {args.scale} on {time.strftime('%Y-%m-%d')}, "
             f"python {platform.python_version()}, {args.workers} workers",
             f"# scale: {json.dumps(scale)}, mix {args.mix}, initial {args.initial or 'a random walk'}"]
    print("\n".join(lines), flush=True)
    summary, curves = {}, {}
    with ProcessPoolExecutor(args.workers) as pool, tempfile.TemporaryDirectory() as tmp:
        for mission in args.missions:
            for ranker in args.rankers:
                finals = []
                for seed in range(scale["seeds"]):
                    config = SearchConfig(mission=mission, estimator=ranker, seed=seed, mix=args.mix,
                                          initial=args.initial or INITIAL[mission],
                                          **{k: v for k, v in scale.items() if k != "seeds"})
                    out = Path(tmp) / f"{mission}-{ranker}-{seed}"
                    started = time.perf_counter()
                    result = search(config, out, executor=pool)
                    points = curve(out)
                    curves[(mission, ranker, seed)] = points
                    finals.append(result.best_mean)
                    line = (f"{mission:12s} {ranker:8s} seed {seed}: best {result.best_mean:8.4g} after "
                            f"{result.budget_used} runs ({time.perf_counter() - started:6.1f} s); curve "
                            + " ".join(f"{u}:{b:.4g}" for u, b in points))
                    print(line, flush=True)
                    lines.append(line)
                summary[(mission, ranker)] = finals
    lines.append("# summary: final best measured score, mean (std) over seeds; and the runs each ranker spent to "
                 "first reach the final score of `all` on the same seed (- : never)")
    first = len(lines)
    for (mission, ranker), finals in summary.items():
        reach = []
        for seed in range(scale["seeds"]):
            target = curves[(mission, "all", seed)][-1][1] if (mission, "all", seed) in curves else None
            hit = [u for u, b in curves[(mission, ranker, seed)] if target is not None and b >= target]
            reach.append(str(hit[0]) if hit else "-")
        lines.append(f"{mission:12s} {ranker:8s} {np.mean(finals):8.4g} ({np.std(finals):.3g})   "
                     f"runs to reach `all`: {' '.join(reach)}")
    print("\n".join(lines[first - 1:]))
    results = Path(__file__).parent / "results"
    results.mkdir(exist_ok=True)
    name = f"search_efficiency_{args.scale}{'_' + args.tag if args.tag else ''}.txt"
    (results / name).write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    sys.exit(main())
