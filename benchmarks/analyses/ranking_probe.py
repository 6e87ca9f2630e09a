"""Which of a neighbourhood's candidates should the search race? Every candidate measured, every rule replayed.

The search ranks each neighbourhood's *visible* candidates by D_WIS and fills the rest of its
top-k with *invisible* ones at random (optimizer.loop, `_select`). From random starts, the logs
of benchmarks/search_efficiency.py show the ranked visible picks measuring worse than the
visible candidates at large (benchmarks/analyses/ranker_in_search.py, section 1): this probe measures why,
and which selection rule buys the most.

Bases: currents the `cued` searches of search_efficiency.py moved through (foraging from random
starts and from elite 947, aggregation, shelter), taken at fixed points of each search's climb and
frozen in benchmarks/results/ranking_probe_bases.json (a fresh checkout, which lacks the run
directories, reuses them). For each base: its traces on the search's 10 seeds, `--neighbourhoods`
(3; the first probe drew 1) neighbourhoods of 30 drawn as the search draws them (mix `cued`), every
candidate classified and predicted as the search does (`optimizer.evidence.judge` and
`predict_visible`: D_WIS, the paired bootstrap of `estimators.improvement`), and every open
candidate (not a duplicate, no-op or twin) and the base measured on 8 fresh common seeds.

Each rule then picks 6 candidates, as the search's top-k does; the search races them and keeps the
best (each neighbourhood on its own; a base's value is the mean over its neighbourhoods). The table
scores a pick the way the search gains from it, without the winner's curse: the
pick with the best paired gain on the first 4 fresh seeds counts with its gain on the other 4,
when its first gain is positive (else 0: the search would keep the current). Random rules are
averaged over 200 draws; the interval is a 95% bootstrap over bases.

Resumable: every (FSM, seed) score goes to benchmarks/runs/ranking_probe/scores.jsonl as it completes.

    .venv/bin/python benchmarks/analyses/ranking_probe.py [--workers 2]     # about 37 min on 2 cores
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from datetime import date
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from optimizer.config import RANK_BY  # noqa: E402
from optimizer.evidence import FLAT, INVISIBLE, VISIBLE, judge, predict_visible
from optimizer.mutations import MutationContext, neighbourhood, observation_counts, operator_of, transition_activity
from optimizer.ranking import ranked_in_turns, slot_counts
from sim.engine import transition_draws
from sim.fsm import parse_fsm
from sim.replay import replay_variant
from sim.runner import SimJob, derive_seeds, run_many, score_job

BENCHMARKS = Path(__file__).resolve().parents[1]  # benchmarks/: this file is benchmarks/analyses/
SCENARIOS = {"foraging-random": ("foraging", 4, (0.25, 0.6)), "foraging-elite": ("foraging", 4, (0.5,)),
             "aggregation-random": ("aggregation", 3, (0.25, 0.6)), "shelter-random": ("shelter", 3, (0.25, 0.6))}
TRACE_RUNS, FRESH_RUNS, K, INVISIBLE_SLOTS, DRAWS, NEIGHBOURHOODS = 10, 8, 6, 4, 200, 3
BASES = BENCHMARKS / "results" / "ranking_probe_bases.json"
PREDICTED = ("delta", "lower", "upper", "p_improve", "expected_gain")  # the prediction fields the rules read


def climb_points(log: Path, fractions: tuple[float, ...]) -> list[str]:
    """The currents at the given fractions of a search's sequence of currents (start and accepted moves)."""
    currents = []
    for line in log.read_text().splitlines():
        e = json.loads(line)
        if e["event"] == "measure" and e["role"] == "initial" and not currents:
            currents.append(e["fsm"])
        elif e["event"] == "decision" and e["accepted"]:
            currents.append(e["fsm"])
    return [currents[min(int(f * len(currents)), len(currents) - 1)] for f in fractions]


def bases() -> list[dict]:
    if BASES.exists():
        return json.loads(BASES.read_text())
    out = []
    for name, (mission, searches, fractions) in SCENARIOS.items():
        for seed in range(searches):
            log = BENCHMARKS / "runs" / "search_efficiency" / "full" / name / "cued" / f"seed-{seed}" / "events.jsonl"
            for f, fsm in zip(fractions, climb_points(log, fractions), strict=True):
                out.append({"scenario": name, "mission": mission, "search_seed": seed, "point": f, "fsm": fsm})
    BASES.write_text(json.dumps(out, indent=1) + "\n")
    return out


def hood_key(index: int, draw: int) -> str:
    """Cache key of a base's `draw`-th neighbourhood (the first keeps the key of the one-neighbourhood probe)."""
    return str(index) if draw == 0 else f"{index}.{draw}"


def neighbourhoods_of(base: dict, index: int, draws: int, workers: int) -> list[list[dict]]:
    """`draws` neighbourhoods of the base, from the same traces, as the search sees them: evidence, prediction."""
    fsm = parse_fsm(base["fsm"])
    seeds = derive_seeds(1000 + index, TRACE_RUNS)
    traces = run_many(fsm, base["mission"], seeds, workers=workers)
    ctx = MutationContext(activity=transition_activity(traces), observations=observation_counts(traces))
    choice_draws = [transition_draws(base["mission"], s, 2500, 20) for s in seeds]

    def is_twin(v) -> bool:
        return all(replay_variant(traces.run(i), fsm, v, d) is not None for i, d in enumerate(choice_draws))

    out = []
    for j in range(draws):
        variants = neighbourhood(fsm, np.random.default_rng([7, index] + [j] * (j > 0)), 30, mix="cued", context=ctx)
        info = judge(fsm, variants, traces, (), is_twin)  # (the search's `known` FSMs are not the probe's concern)
        predict_visible(info, fsm, variants, traces, "dwis", {})
        out.append([{"fsm": c["fsm"], "operator": operator_of(c["label"]), "evidence": c["evidence"],
                     **{k: c[k] for k in PREDICTED if k in c}} for c in info])
    return out


Rule = Callable[[list[dict], np.random.Generator], list[int]]
#: the search's ranking keys (`--rank-by`), and three only the probe ranks by
RANK_KEYS: dict[str, Callable[[dict], float]] = {**RANK_BY, "upper": lambda c: c["upper"],
                                                "-estimate": lambda c: -c["delta"],
                                                "|estimate|": lambda c: abs(c["delta"])}


def _random(pool: list[int], rng: np.random.Generator, n: int) -> list[int]:
    return [pool[j] for j in rng.permutation(len(pool))[:n]]


def split_rule(key: str | None, invisible_slots: int = INVISIBLE_SLOTS, top_half: bool = False) -> Rule:
    """The search's rule: visible candidates ranked as the search ranks them by `key` (RANK_KEYS, several joined
    by '+' take the slots in turns; None: at random; `top_half`: only those predicted above the neighbourhood's
    median delta), up to `invisible_slots` invisible ones at random; a short pool leaves its slots to the other."""
    def rule(cands: list[dict], rng: np.random.Generator) -> list[int]:
        seen = [i for i, c in enumerate(cands) if c["evidence"] == VISIBLE]
        blind = [i for i, c in enumerate(cands) if c["evidence"] in (INVISIBLE, FLAT)]
        if top_half and seen:
            median = np.median([cands[i]["delta"] for i in seen])
            seen = [i for i in seen if cands[i]["delta"] > median] or seen
        seen = ranked_in_turns(seen, cands, key.split("+"), RANK_KEYS) if key else _random(seen, rng, len(seen))
        n_seen, n_blind = slot_counts(len(seen), len(blind), K, invisible_slots)
        return seen[:n_seen] + _random(blind, rng, n_blind)
    return rule


def ranked_then_random_rule(key: str, ranked: int = K - INVISIBLE_SLOTS) -> Rule:
    """Up to `ranked` visible candidates by `key` (RANK_KEYS), the rest at random over every other open candidate."""
    def rule(cands: list[dict], rng: np.random.Generator) -> list[int]:
        seen = [i for i, c in enumerate(cands) if c["evidence"] == VISIBLE]
        top = ranked_in_turns(seen, cands, [key], RANK_KEYS)[:ranked]
        rest = [i for i, c in enumerate(cands) if c["evidence"] in (VISIBLE, INVISIBLE, FLAT) and i not in top]
        return top + _random(rest, rng, K - len(top))
    return rule


def random_rule(cands: list[dict], rng: np.random.Generator) -> list[int]:
    return _random([i for i, c in enumerate(cands) if c["evidence"] in (VISIBLE, INVISIBLE, FLAT)], rng, K)


def screen_rule(quantile: float) -> Rule:
    """Random over the open candidates, less the visible ones predicted in the bottom `quantile` of deltas."""
    def rule(cands: list[dict], rng: np.random.Generator) -> list[int]:
        seen = [i for i, c in enumerate(cands) if c["evidence"] == VISIBLE]
        cut = np.quantile([cands[i]["delta"] for i in seen], quantile) if seen else 0.0
        pool = [i for i, c in enumerate(cands) if c["evidence"] in (INVISIBLE, FLAT)
                or (c["evidence"] == VISIBLE and c["delta"] >= cut)]
        return _random(pool, rng, K)
    return rule


#: the spread, -delta, |delta| and turns rules were added after the 3-neighbourhood data were in: chosen post hoc
#: among many, so the ninth run of benchmarks/search_efficiency.py tests them on fresh searches (cued-spread, and
#: cued-turns after cued-spread lost the elite)
RULES: dict[str, Rule] = {
    "random (all open)": random_rule,
    "2 visible by delta + 4 invisible (default)": split_rule("estimate"),
    "2 visible by lower bound + 4 invisible": split_rule("lcb"),
    "2 visible by p_improve + 4 invisible": split_rule("p-improve"),
    "2 visible by expected gain + 4 invisible": split_rule("ei"),
    "2 visible by upper bound + 4 invisible": split_rule("upper"),
    "2 visible at random + 4 invisible": split_rule(None),
    "2 visible by spread + 4 invisible": split_rule("spread"),
    "1 by p_improve, 1 by spread + 4 invisible": split_rule("p-improve+spread"),
    "2 visible by -delta + 4 invisible": split_rule("-estimate"),
    "4 visible by delta + 2 invisible": split_rule("estimate", 2),
    "4 visible by p_improve + 2 invisible": split_rule("p-improve", 2),
    "4 visible at random + 2 invisible": split_rule(None, 2),
    "4 visible at random from the top half + 2 invisible": split_rule(None, 2, top_half=True),
    "6 visible by delta (plain top-k)": split_rule("estimate", 0),
    "6 visible by p_improve": split_rule("p-improve", 0),
    "6 visible by expected gain": split_rule("ei", 0),
    "6 visible by upper bound": split_rule("upper", 0),
    "6 visible at random": split_rule(None, 0),
    "6 visible by spread": split_rule("spread", 0),
    "6 visible by -delta": split_rule("-estimate", 0),
    "6 visible by |delta|": split_rule("|estimate|", 0),
    "6 visible at random from the top half": split_rule(None, 0, top_half=True),
    "2 visible by delta + 4 at random over the rest": ranked_then_random_rule("estimate"),
    "2 visible by p_improve + 4 at random over the rest": ranked_then_random_rule("p-improve"),
    "2 visible by expected gain + 4 at random over the rest": ranked_then_random_rule("ei"),
    "1 visible by delta + 5 at random over the rest": ranked_then_random_rule("estimate", 1),
    "random, bottom quarter of visible screened out": screen_rule(0.25),
    "random, bottom half of visible screened out": screen_rule(0.5),
}


def pick_value(picks: list[int], gains_a: np.ndarray, gains_b: np.ndarray) -> float:
    """The fresh (second-half) gain of the pick best on the first half, if that one improves."""
    if not picks:
        return 0.0
    best = max(picks, key=lambda i: gains_a[i])
    return float(gains_b[best]) if gains_a[best] > 0 else 0.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--neighbourhoods", type=int, default=NEIGHBOURHOODS, help="neighbourhoods drawn per base")
    args = ap.parse_args()
    t0 = time.time()
    run_dir = BENCHMARKS / "runs" / "ranking_probe"
    run_dir.mkdir(parents=True, exist_ok=True)
    store, hoods = run_dir / "scores.jsonl", run_dir / "neighbourhoods.json"
    done: dict[tuple[str, str, int], float] = {}
    if store.exists():
        for line in store.read_text().splitlines():
            row = json.loads(line)
            done[row["mission"], row["fsm"], row["seed"]] = row["score"]
    all_bases = bases()
    cands = json.loads(hoods.read_text()) if hoods.exists() else {}
    keys = [[hood_key(i, j) for j in range(args.neighbourhoods)] for i in range(len(all_bases))]
    for i, b in enumerate(all_bases):  # traces are cheap next to the measurements: kept as the predictions only
        stale = [k for k in keys[i] if k not in cands or any(c["evidence"] == VISIBLE and "upper" not in c
                                                              for c in cands[k])]
        if stale:  # deterministic: a recomputed neighbourhood is the cached one, with any new prediction fields
            cands.update(zip(keys[i], neighbourhoods_of(b, i, args.neighbourhoods, args.workers), strict=True))
            hoods.write_text(json.dumps(cands))
    fresh = derive_seeds(2000, FRESH_RUNS)
    jobs = [SimJob(t, b["mission"], s) for i, b in enumerate(all_bases)
            for t in dict.fromkeys([b["fsm"], *(c["fsm"] for k in keys[i] for c in cands[k] if c["evidence"] in
                                                (VISIBLE, INVISIBLE, FLAT))])
            for s in fresh if (b["mission"], t, s) not in done]
    with store.open("a") as f, ProcessPoolExecutor(args.workers) as pool:
        futures = {pool.submit(score_job, job): job for job in jobs}
        for fut in as_completed(futures):
            job = futures[fut]
            done[job.mission, job.fsm, job.seed] = fut.result()
            f.write(json.dumps({"mission": job.mission, "fsm": job.fsm, "seed": job.seed,
                                "score": done[job.mission, job.fsm, job.seed]}) + "\n")
            f.flush()
    sessions = run_dir / "sessions.jsonl"  # each call's wall time and runs: the total is the cost
    if jobs or not sessions.exists():
        with sessions.open("a") as f:
            f.write(json.dumps({"wall_s": round(time.time() - t0, 1), "runs": len(jobs),
                                "workers": args.workers}) + "\n")
    calls = [json.loads(line) for line in sessions.read_text().splitlines()]
    report(all_bases, keys, cands, done, fresh, f"# wall {sum(c['wall_s'] for c in calls):.0f} s over {len(calls)} "
           f"call(s) that simulated, {sum(c['runs'] for c in calls)} runs measured "
           f"(and {TRACE_RUNS} trace runs per base)")


def report(all_bases: list[dict], keys: list[list[str]], cands: dict, done: dict, fresh: list[int],
           cost: str) -> None:
    half = FRESH_RUNS // 2
    lines = [f"# benchmarks/analyses/ranking_probe.py: every open candidate of {len(keys[0])} neighbourhood(s) "
             "per base "
             f"measured on {FRESH_RUNS} fresh seeds", f"# {date.today()}, python {platform.python_version()}; "
             f"2500 steps, 20 robots; predictions from {TRACE_RUNS} runs of the base (D_WIS, mix cued)", cost]
    by_scenario: dict[str, list[dict]] = {}
    for i, b in enumerate(all_bases):
        base = np.array([done[b["mission"], b["fsm"], s] for s in fresh])
        hoods = [cands[k] for k in keys[i]]
        for c in (c for cs in hoods for c in cs):
            if c["evidence"] in (VISIBLE, INVISIBLE, FLAT):
                c["gain"] = np.array([done[b["mission"], c["fsm"], s] for s in fresh]) - base
        by_scenario.setdefault(b["scenario"], []).append({"base": b, "hoods": hoods, "mean": float(base.mean())})
    lines.append("\n## 1. candidates by evidence and prediction: mean paired gain over the base on the fresh seeds, "
                 "share that improve, and kept gain (the gain on the last half of the seeds of a candidate whose "
                 "gain on the first half is positive, else 0: what one candidate adds to a race)")
    for name, items in by_scenario.items():
        lines.append(f"{name} ({len(items)} bases, base means "
                     f"{', '.join(format(it['mean'], '.3g') for it in items)})")
        rows = [c for it in items for cs in it["hoods"] for c in cs if "gain" in c]
        groups = {"invisible": [c for c in rows if c["evidence"] in (INVISIBLE, FLAT)],
                  "visible": [c for c in rows if c["evidence"] == VISIBLE]}
        for cs in (cs for it in items for cs in it["hoods"]):  # visible candidates split at their hood's median
            seen = [c for c in cs if c["evidence"] == VISIBLE]
            if seen:
                med = np.median([c["delta"] for c in seen])
                top = max(seen, key=lambda c: c["delta"])
                groups.setdefault("  visible, predicted above the hood's median", []).extend(
                    c for c in seen if c["delta"] > med)
                groups.setdefault("  visible, predicted at or below it", []).extend(
                    c for c in seen if c["delta"] <= med)
                groups.setdefault("  visible, the hood's top prediction", []).append(top)
        for g, cs in groups.items():
            if cs:
                gain = np.array([c["gain"].mean() for c in cs])
                kept = np.mean([c["gain"][half:].mean() if c["gain"][:half].mean() > 0 else 0.0 for c in cs])
                lines.append(f"  {g:46s} n={len(cs):4d}  mean gain {gain.mean():+9.4g}  improves: "
                             f"{np.mean(gain > 0):4.0%}  kept gain {kept:+9.4g}")
    lines.append(f"\n## 2. rules picking {K} per neighbourhood: the fresh gain the search would keep "
                 "(mean over bases of the mean over their neighbourhoods [95% bootstrap over bases])")
    rng = np.random.default_rng(0)
    for name, items in by_scenario.items():
        lines.append(name)
        for rule_name, rule in RULES.items():
            values = []
            for it in items:
                per_hood = []
                for cs in it["hoods"]:
                    ga = np.array([c["gain"][:half].mean() if "gain" in c else -np.inf for c in cs])
                    gb = np.array([c["gain"][half:].mean() if "gain" in c else 0.0 for c in cs])
                    draws = np.random.default_rng(1)
                    per_hood.append(np.mean([pick_value(rule(cs, draws), ga, gb) for _ in range(DRAWS)]))
                values.append(np.mean(per_hood))
            v = np.array(values)
            boots = [rng.choice(v, len(v)).mean() for _ in range(2000)]
            lo, hi = np.percentile(boots, [2.5, 97.5])
            lines.append(f"  {rule_name:48s} {v.mean():+9.4g} [{lo:+.4g}, {hi:+.4g}]")
    lines.append("\n## 3. within-neighbourhood Spearman of the visible candidates' predictions with their measured "
                 "mean gain (neighbourhoods with at least 5 visible candidates; mean over them)")
    for name, items in by_scenario.items():
        cells = []
        for key in ("delta", "lower", "upper", "p_improve", "expected_gain"):
            rhos = [spearmanr([c[key] for c in seen], [c["gain"].mean() for c in seen])[0]
                    for it in items for cs in it["hoods"]
                    if len(seen := [c for c in cs if c["evidence"] == VISIBLE]) >= 5]
            cells.append(f"{key} {np.nanmean(rhos):+.2f}")
        lines.append(f"  {name:20s} {'; '.join(cells)} ({len(rhos)} neighbourhoods)")
    out = BENCHMARKS / "results" / "ranking_probe.txt"
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
