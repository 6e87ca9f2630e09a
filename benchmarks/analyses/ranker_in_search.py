"""Does the ranker predict what the search then measures? Read off the search logs of search_efficiency.py.

No simulation: every number comes from the event logs of finished searches (`--runs-dir`, default
benchmarks/runs/search_efficiency/full). Two questions:

1. **Prediction.** For every candidate raced from the estimator's *visible* slots, its predicted gain
   over the current (`expected_gain`, `p_improve`, `delta`, `spread` = upper - lower, as logged)
   against its measured gain on the race's first stage (the mean paired difference to the current on
   the first seeds; every raced candidate has it, so there is no survival bias). Spearman's rho with a
   95% bootstrap interval.
2. **Where real improvements come from.** For every accepted improvement, the gain on the seeds that
   selected it against the gain on the fresh seeds of the next epoch (the `baseline`), by mutation
   operator and slot. Fresh gains are unbiased; a selected gain without a fresh one is the winner's curse.
   Per slot (each arm) and per mutation operator (every arm of a scenario pooled): the candidates raced,
   the runs they cost and the fresh gain their accepted improvements bought per 100 of those runs.

    .venv/bin/python benchmarks/analyses/ranker_in_search.py            # writes benchmarks/results/ranker_in_search.txt
"""

from __future__ import annotations

import argparse
import json
import sys
import zlib
from collections import defaultdict
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from optimizer.mutations import operator_of

BENCHMARKS = Path(__file__).resolve().parents[1]  # benchmarks/: this file is benchmarks/analyses/
ROOT = BENCHMARKS.parent
PREDICTIONS = ("expected_gain", "p_improve", "delta", "spread")  # spread: upper - lower (logged since the ninth run)


Costs = dict[str, dict[str, dict[str, float]]]  # "slot" or "operator" -> its name -> raced, runs, replayed


def read_search(path: Path) -> tuple[list[dict], list[dict], Costs]:
    """(visible candidates with prediction and first-stage gain, accepted improvements with both gains,
    per slot and per mutation operator the candidates raced and the runs they cost)."""
    raced: list[dict] = []
    accepted: list[dict] = []
    costs: Costs = {group: defaultdict(lambda: {"raced": 0, "runs": 0, "replayed": 0})
                    for group in ("slot", "operator")}
    current: list[float] | None = None
    last: dict[str, list[float]] = {}
    chosen: dict[str, tuple[str, dict]] = {}
    first_stage: int | None = None  # seeds of a race's first stage (every raced candidate reaches it)
    pending: dict | None = None
    for line in path.read_text().splitlines():
        e = json.loads(line)
        kind = e["event"]
        if kind == "measure":
            last[e["fsm"]] = e["scores"]
            if e["role"] in ("initial", "baseline"):
                current = e["scores"]
            if e["role"] == "candidate":
                first_stage = e["runs"] if first_stage is None else first_stage
                for group, name in (("slot", e["slot"]), ("operator", operator_of(e["label"]))):
                    costs[group][name]["runs"] += e["new_runs"]
                    costs[group][name]["replayed"] += e.get("replayed", 0)  # read off the current's traces: free
                    costs[group][name]["raced"] += e["runs"] == first_stage
            if e["role"] == "candidate" and e["fsm"] in chosen and e["runs"] == first_stage:
                slot, cand = chosen.pop(e["fsm"])
                if slot == "visible" and current is not None:
                    gain = float(np.mean(np.subtract(e["scores"], current[: e["runs"]])))
                    spread = cand["upper"] - cand["lower"] if "upper" in cand else None
                    raced.append({**{k: cand.get(k) for k in PREDICTIONS}, "spread": spread, "gain": gain})
        elif kind == "neighbourhood":
            chosen = {e["candidates"][i]["fsm"]: (slot, e["candidates"][i]) for i, slot in
                      zip(e["chosen"], e["slots"], strict=True)}
        elif kind == "decision":
            if e["accepted"]:
                current = last[e["fsm"]]
            if e["improved"]:
                pending = e
        elif kind == "baseline" and pending is not None:
            accepted.append({"operator": operator_of(pending["label"]), "slot": pending["slot"],
                             "selected": pending["mean"] - pending["current_mean"],
                             "fresh": e["mean"] - pending["current_mean"]})
            pending = None
        elif kind in ("population", "restart"):
            current = last[e["fsm"]]
    return raced, accepted, costs


def spearman_ci(x: np.ndarray, y: np.ndarray, rng: np.random.Generator, n_boot: int = 2000) -> tuple[float, float,
                                                                                                       float]:
    rho = float(spearmanr(x, y)[0])
    idx = rng.integers(0, len(x), size=(n_boot, len(x)))
    boots = [spearmanr(x[i], y[i])[0] for i in idx]
    lo, hi = np.nanpercentile(boots, [2.5, 97.5])
    return rho, float(lo), float(hi)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs-dir", type=Path, default=BENCHMARKS / "runs" / "search_efficiency" / "full")
    parser.add_argument("--out", type=Path, default=BENCHMARKS / "results" / "ranker_in_search.txt")
    args = parser.parse_args()
    shown = args.runs_dir.relative_to(ROOT) if args.runs_dir.is_relative_to(ROOT) else args.runs_dir
    lines = [f"# ranker_in_search.py over {shown}: finished searches that rank with an estimator; no simulation",
             "# 1. visible candidates: predicted gain vs measured first-stage paired gain "
             "(Spearman rho [95% bootstrap])"]
    operators: dict[tuple[str, str], list[dict]] = defaultdict(list)
    slot_rows: list[tuple[str, str, str, dict]] = []
    operator_rows: list[tuple[str, str, dict]] = []
    for scenario in sorted(p for p in args.runs_dir.iterdir() if p.is_dir()):
        by_operator: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
        for arm in sorted(p for p in scenario.iterdir() if p.is_dir()):
            logs = [p / "events.jsonl" for p in sorted(arm.glob("seed-*"))
                    if (p / "events.jsonl").exists() and '"event": "end"' in (p / "events.jsonl").read_text()]
            if not logs:
                continue
            raced, accepted = [], []
            slots: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
            for log in logs:
                r, a, costs = read_search(log)
                raced += r
                accepted += a
                for group, pooled in (("slot", slots), ("operator", by_operator)):
                    for name, stats in costs[group].items():
                        for key, value in stats.items():
                            pooled[name][key] += value
            for a in accepted:
                for pooled, name in ((slots, a["slot"]), (by_operator, a["operator"])):
                    pooled[name]["accepted"] += 1
                    pooled[name]["gain"] += a["fresh"]
            slot_rows += [(scenario.name, arm.name, slot, {k: int(v) if k != "gain" else v for k, v in s.items()})
                          for slot, s in sorted(slots.items()) if s["raced"]]
            for a in accepted:
                operators[(scenario.name, a["operator"])].append({**a, "arm": arm.name})
            rows = [r for r in raced if r["expected_gain"] is not None]
            if len(rows) < 20:
                continue
            cells = []
            for key in PREDICTIONS:
                keyed = [r for r in rows if r[key] is not None]
                if len(keyed) < 20:
                    continue
                # a generator per row: a row's interval does not move when other arms' rows come or go
                row_rng = np.random.default_rng(zlib.crc32(f"{scenario.name}/{arm.name}/{key}".encode()))
                rho, lo, hi = spearman_ci(np.array([r[key] for r in keyed], dtype=float),
                                          np.array([r["gain"] for r in keyed]), row_rng)
                cells.append(f"{key} {rho:+.2f} [{lo:+.2f}, {hi:+.2f}]")
            lines.append(f"{scenario.name:20s} {arm.name:11s} n={len(rows):4d} ({len(logs)} searches): "
                         + "; ".join(cells))
        operator_rows += [(scenario.name, op, s) for op, s in
                          sorted(by_operator.items(), key=lambda kv: -kv[1]["gain"] / max(kv[1]["runs"], 1))]
    lines.append("\n# 2. accepted improvements, every arm: mean gain over the current on the selecting seeds "
                 "and on the next epoch's fresh seeds, by operator")
    for (scenario, op), rows in sorted(operators.items()):
        sel = np.mean([r["selected"] for r in rows])
        fresh = np.array([r["fresh"] for r in rows])
        lines.append(f"{scenario:20s} {op:24s} n={len(rows):3d} selected {sel:+9.3f}  fresh {fresh.mean():+9.3f}  "
                     f"fresh > 0: {np.mean(fresh > 0):.0%}")
    lines.append("\n# 3. by slot, per arm (visible: ranked by the estimator; invisible: the invisible share; random, "
                 "all: baseline rankers): candidates raced, runs they cost (and runs replayed for free, sim.replay), "
                 "improvements accepted, and the fresh gain those bought per 100 runs of the slot")
    for scenario, arm, slot, s in slot_rows:
        lines.append(f"{scenario:20s} {arm:11s} {slot:10s} raced {s['raced']:5d} runs {s['runs']:6d} "
                     f"(+{s['replayed']:4d} replayed) accepted "
                     f"{s['accepted']:4d} fresh gain per 100 runs {100 * s['gain'] / max(s['runs'], 1):+10.3f}")
    lines.append("\n# 4. by mutation operator, every arm of a scenario pooled, best first: candidates raced, runs "
                 "they cost, improvements accepted, and the fresh gain those bought per 100 runs of the operator")
    for scenario, op, s in operator_rows:
        lines.append(f"{scenario:20s} {op:24s} raced {int(s['raced']):5d} runs {int(s['runs']):6d} accepted "
                     f"{int(s['accepted']):4d} fresh gain per 100 runs {100 * s['gain'] / max(s['runs'], 1):+10.3f}")
    text = "\n".join(lines) + "\n"
    print(text)
    args.out.write_text(text)


if __name__ == "__main__":
    sys.exit(main())
