"""How often does `make run`'s search beat the Chocolate elites? Its exact settings over 10 search seeds.

`make run` searches foraging from scratch with the default settings and the Makefile's DEMO_BUDGET
(chosen so the whole command fits in about 3 minutes on 2 cores). This runs that search for seeds
0..9 (each in its own directory under benchmarks/runs/demo_settings/, resumed where it stopped) and
scores elites 947 and 1225 (the best Chocolate elite in ARGoS) on the same 30 fresh test seeds.
Records: benchmarks/results/demo_settings.jsonl (one line per finished seed), report
benchmarks/results/demo_settings.txt.

    .venv/bin/python benchmarks/demo_settings.py            # ~3 min a seed on 2 cores; run again to continue
    .venv/bin/python benchmarks/demo_settings.py --report-only
"""

from __future__ import annotations

import argparse
import json
import platform
import re
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))

from optimizer import SearchConfig, fresh_seeds, search  # noqa: E402
from sim.runner import score_many  # noqa: E402
from sim.version import SIMULATOR_VERSION  # noqa: E402

RECORDS = HERE / "results" / "demo_settings.jsonl"
ELITES = ("947", "1225")


def demo_budget() -> int:
    """The budget `make run` uses (the Makefile is the one place it is set)."""
    return int(re.search(r"^DEMO_BUDGET := (\d+)$", (ROOT / "Makefile").read_text(), re.M).group(1))


def elites() -> dict[str, str]:
    lines = (ROOT / "tests" / "data" / "chocolate_foraging_elites.txt").read_text().splitlines()
    found = {line.split()[1]: line for line in lines if line.startswith("--fsm-config")}
    return {i: found[i] for i in ELITES}


def read_records() -> dict[int, dict]:
    if not RECORDS.exists():
        return {}
    return {r["seed"]: r for r in map(json.loads, RECORDS.read_text().splitlines())
            if r["simulator"] == SIMULATOR_VERSION}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--report-only", action="store_true")
    args = parser.parse_args()
    budget, records = demo_budget(), read_records()
    runs_dir = HERE / "runs" / "demo_settings"
    if not args.report_only:
        for seed in range(args.seeds):
            if seed in records and records[seed]["budget"] == budget:
                continue
            config = SearchConfig(mission="foraging", budget=budget, seed=seed)
            start = time.perf_counter()
            result = search(config, runs_dir / f"budget-{budget}" / f"seed-{seed}", workers=args.workers)
            record = {"seed": seed, "budget": budget, "simulator": SIMULATOR_VERSION,
                      "best_test": result.best_test_mean, "start_test": result.start_test_mean,
                      "best_fsm": result.best_fsm, "budget_used": result.budget_used,
                      "wall_s": round(time.perf_counter() - start, 1), "load": round(_load(), 2)}
            with RECORDS.open("a") as fh:
                fh.write(json.dumps(record) + "\n")
            records[seed] = record
            print(f"seed {seed}: test {result.best_test_mean:.1f} in {record['wall_s']:.0f} s", flush=True)
    scores = score_many(list(elites().values()), "foraging", fresh_seeds(30), workers=args.workers).mean(axis=1)
    report = _report(budget, records, dict(zip(ELITES, scores, strict=True)))
    print(report)
    (HERE / "results" / "demo_settings.txt").write_text(report)


def _load() -> float:
    try:
        return float(Path("/proc/loadavg").read_text().split()[0])
    except OSError:
        return float("nan")


def _report(budget: int, records: dict[int, dict], elite: dict[str, float]) -> str:
    rows = sorted((r for r in records.values() if r["budget"] == budget), key=lambda r: r["seed"])
    tests = np.array([r["best_test"] for r in rows])
    lines = [f"# make run's search (foraging from scratch, default settings, budget {budget}), simulator version "
             f"{SIMULATOR_VERSION}; {time.strftime('%Y-%m-%d')}, python {platform.python_version()}",
             "# command: .venv/bin/python benchmarks/demo_settings.py; test score: mean over the 30 fresh seeds",
             "elites on the same seeds: " + ", ".join(f"{k} {v:.1f}" for k, v in elite.items()),
             "seed  test score  start  wall s  load"]
    lines += [f"{r['seed']:>4d}  {r['best_test']:10.1f}  {r['start_test']:5.1f}  {r['wall_s']:6.0f}  {r['load']:4.1f}"
              for r in rows]
    if rows:
        lines.append(f"{len(rows)} seeds: median {np.median(tests):.1f} [{tests.min():.1f}, {tests.max():.1f}]; "
                     + "; ".join(f"above {k} ({v:.1f}) in {int((tests > v).sum())} of {len(rows)}"
                                 for k, v in elite.items()))
        lines.append("wall times under a load above 2 (another job on the 2 cores) are not the demo's own time")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
