"""What a new state is worth, drawn at random (`add_state`) or entered on an occasional cue (`add_cued_state`).

Foraging, behind elite 947 without its stop state (the two exploration states every search from
the elite reaches first): N new states from each operator, each simulated on the same 5 seeds at
2500 steps, 20 robots. The cue comes from the base's traces on 10 other seeds. For `add_state`
the table also splits its draws by whether their entry falls inside the cue's bounds, which is
the evidence for them (optimizer.mutations.CUE_MAX_RATE).

Resumable: every (FSM, seed) score is appended to benchmarks/runs/cued_states/scores.jsonl as it
completes and never recomputed.

    .venv/bin/python benchmarks/analyses/cued_states.py [--designs 300] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from datetime import date
from pathlib import Path

import numpy as np

from optimizer.mutations import (
    MutationContext,
    _entry_fits,
    add_cued_state,
    add_state,
    observation_counts,
    transition_activity,
)
from sim.fsm import emit_fsm, parse_fsm, remove_state
from sim.runner import SimJob, derive_seeds, run_many, score_job

BENCHMARKS = Path(__file__).resolve().parents[1]  # benchmarks/: this file is benchmarks/analyses/
ROOT = BENCHMARKS.parent
sys.path.insert(0, str(ROOT))

from benchmarks.search_efficiency import ELITE_947  # noqa: E402

MISSION, RUNS, TRACE_RUNS = "foraging", 5, 10


def draw(operator, base, ctx, n: int, seed: int) -> list[str]:
    rng, out = np.random.default_rng(seed), []
    while len(out) < n:
        variant = operator(base, rng, ctx)
        if variant is not None:
            out.append(emit_fsm(variant.fsm, with_id=False))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--designs", type=int, default=300, help="new states per operator")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    t0 = time.time()
    base = remove_state(parse_fsm(ELITE_947), 1).fsm
    base_text = emit_fsm(base, with_id=False)
    traces = run_many(base_text, MISSION, derive_seeds(1, TRACE_RUNS), workers=args.workers)
    ctx = MutationContext(activity=transition_activity(traces), observations=observation_counts(traces))
    designs = {"add_state": draw(add_state, base, ctx, args.designs, 10),
               "add_cued_state": draw(add_cued_state, base, ctx, args.designs, 11)}
    seeds = derive_seeds(2, RUNS)
    store = BENCHMARKS / "runs" / "cued_states" / "scores.jsonl"
    store.parent.mkdir(parents=True, exist_ok=True)
    done = {}
    if store.exists():
        for line in store.read_text().splitlines():
            row = json.loads(line)
            done[row["fsm"], row["seed"]] = row["score"]
    jobs = [SimJob(t, MISSION, s) for t in dict.fromkeys([base_text, *designs["add_state"],
                                                           *designs["add_cued_state"]]) for s in seeds
            if (t, s) not in done]
    with store.open("a") as f, ProcessPoolExecutor(args.workers) as pool:
        futures = {pool.submit(score_job, job): job for job in jobs}
        for fut in as_completed(futures):
            job = futures[fut]
            done[job.fsm, job.seed] = fut.result()
            f.write(json.dumps({"fsm": job.fsm, "seed": job.seed, "score": done[job.fsm, job.seed]}) + "\n")
            f.flush()

    def mean(text: str) -> float:
        return float(np.mean([done[text, s] for s in seeds]))

    start = mean(base_text)
    lines = [f"# benchmarks/analyses/cued_states.py --designs {args.designs}: new states behind elite 947 without its "
             "stop state (foraging)",
             f"# {date.today()}, python {platform.python_version()}; {MISSION}, 2500 steps, 20 robots; "
             f"each design's mean over the same {RUNS} seeds; cue from {TRACE_RUNS} other runs of the base",
             f"# base (947 minus state 1): {start:.1f}",
             "# columns: designs, mean score, share above the base, 5 and 10 above it, below half of it",
             f"{'designs':34s} {'n':>4s} {'mean':>6s} {'> base':>7s} {'>= +5':>7s} {'>= +10':>7s} {'< half':>7s}"]
    def entry_fits(text: str) -> bool:  # the entry of the new state (2) from its source
        source, tr = next((i, tr) for i, s in enumerate(parse_fsm(text).states[:2]) for tr in s.transitions
                          if tr.target == 2)
        return _entry_fits(tr, ctx.observations[source])

    fits = {t for t in designs["add_state"] if entry_fits(t)}
    groups = {"add_state": designs["add_state"],
              "  of which entered within the cue": [t for t in designs["add_state"] if t in fits],
              "  of which entered outside it": [t for t in designs["add_state"] if t not in fits],
              "add_cued_state": designs["add_cued_state"]}
    for name, texts in groups.items():
        m = np.array([mean(t) for t in texts])
        lines.append(f"{name:34s} {len(m):4d} {m.mean():6.1f} {np.mean(m > start):7.1%} {np.mean(m >= start + 5):7.1%} "
                     f"{np.mean(m >= start + 10):7.1%} {np.mean(m < start / 2):7.1%}")
    sessions = store.parent / "sessions.jsonl"  # each call's wall time and runs: the total is the cost
    with sessions.open("a") as f:
        f.write(json.dumps({"wall_s": round(time.time() - t0, 1), "runs": len(jobs), "workers": args.workers}) + "\n")
    calls = [json.loads(line) for line in sessions.read_text().splitlines()]
    lines.append(f"# wall {sum(c['wall_s'] for c in calls):.0f} s over {len(calls)} call(s), "
                 f"{sum(c['runs'] for c in calls)} runs scored ({', '.join(str(c['workers']) for c in calls)} workers)")
    out = BENCHMARKS / "results" / "cued_states.txt"
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
