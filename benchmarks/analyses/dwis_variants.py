"""Preregistered D_WIS variants against D_WIS, on every local-search replicate's neighbourhoods (p_3) and the
prediction experiments' targets (within-base Spearman): issue 10, why D_WIS ranks shelter's neighbours worse
than random.

- `dwis window=300` ("dwis-w300"). D_WIS (the thesis's Algorithm 1, as the reference defines it) weights the
  discounted return g_t of a rewarded step by the likelihood ratio of every decision from t to the episode's
  end, some 2,500 steps, while g_t fades within a few hundred (gamma = 0.99). The decisions after the return
  has faded leave its expectation unchanged, so their ratios only add variance, and with self-normalised
  weights a heavy-tailed weight can turn a harmful change into a predicted gain (p_k_replicates.py's false
  gains: shelter dwis 22 %, dawis 7 %). The window keeps decisions t .. t+L-1: biased where a decision more
  than L steps before a reward changes it. L = 300 (gamma^300 = 0.049, the first L at which the return's
  remaining weight is below 5 %), fixed from gamma in commit da78c53, before any replicate was scored with it.
- `dwis reward=credit` ("dwis-credit"). With the reference's swarm reward r_t / N every robot's records carry
  the whole swarm's return, weighted by that robot's own decisions alone: in shelter a robot far from the
  shelter records the others' time inside it. The mission's per-robot credit (the robot inside the shelter,
  the robot that delivered the item, the robot's share of the fuller spot) gives each robot's weight its own
  return. Added after dwis-w300's shelter and aggregation results (which it does not change), before any
  data of its own.
- `dwis impossible=lower` ("dwis-lower"). Among shelter's clearly harmful targets that dwis predicts as gains,
  many are predicted at the base's mean to a fraction of a percent, with weights near 1 on nearly every
  record: changes (a transition re-routed, an initial state moved) whose new behaviour the base's robots
  seldom reach. A record whose future holds a decision the target cannot take gets weight 0 and drops out of
  D_WIS's self-normalised mean, so the records that never met the change speak for the ones that did. Here
  such a record keeps the weight of its decisions before the impossible one and carries the return it
  collected before it: rewards being >= 0, a lower bound. Motivated by replicates 0-2 of every mission
  (seen), so its values there are not a test; fixed before replicate 3 of shelter was simulated, which is
  its held-out test (HELD_OUT_FROM).
- `dwis window=100` ("dwis-w100"). dwis-w300 moved shelter's false gains from 22 % to 16 % only, while
  dawis and pdis, which weight each reward by the decisions before it, are at 7 and 4 %: most of a dense
  shelter return lies in its first tens of steps. L = 100 = 1 / (1 - gamma), the mean horizon of the
  discount. Chosen after seeing dwis-w300 on replicates 0-2 (so its values there are not a test), fixed
  before replicate 3 of shelter existed: that is its held-out test.

- `dwis-w100+op`: dwis-w100 where importance sampling sees the target, and the operators' record (the
  cross-fitted `thesis_experiments.operator_gain_predictions`, as `dwis+op`) where it does not. Both halves
  were ahead of dwis in foraging on replicates 0-3 (dwis-w100 +14 [2, 26] pooled; dwis+op held out +11
  [1, 23]), so their sum is the next candidate there; fixed on 2026-12-24, after replicate 3, so its test
  is on replicates not yet simulated: 4 on in foraging and shelter, 3 on in aggregation.

- `dwis strata=10` ("dwis-strata"). Why shelter's false gains (2026-12-24, on one base of each mission: shelter
  replicate 1's search-turns-replace-seed-5, foraging 947 and aggregation search-default-seed-2 of replicate
  0): D_WIS's weight for a record is the product of the robot's decisions from the record to the episode's
  end, so an early record's weight multiplies more ratios than a late one's, and under any real change the
  products of the base's decisions shrink and spread with their length. Self-normalised within a
  (run, state) group, the weights then move the group's mean toward its late records: every visible target
  of the three bases moves the weighted mean record time later, by +30 to +470 steps in shelter and up to
  +1,170 in foraging and aggregation. Within a group the return g rises with time in shelter (median
  Spearman +0.44: robots gather in the shelter, and its reward is the count inside), and falls in foraging
  (-0.18) and aggregation (-0.46; the last steps' returns are cut at the episode's end, aggregation's
  rewards come early). So the same shift reads as a gain in shelter and as a loss elsewhere, growing with
  how far the target is from the base and not with what it does. The strata self-normalise within 10 equal
  time bins of a state's records (250 steps, 2.5 discount horizons) and average the bins with the base's
  record counts, so a weight can move a state's mean only among records of the same time. B = 10 fixed
  before the variant was scored on any target; the three bases above are where the mechanism was read, so
  the replicates holding them are not a clean test of it; foraging's replicate 5, simulated after, is.

No other setting of any is tried here. The base traces come from each
report's run directory (its RunStore), re-simulated on the report's seeds where missing (10 bases x 30 runs a
replicate, 8 x 30 a prediction experiment; the simulator is deterministic, and `dwis` recomputed from them
must equal the committed dwis_pred, which is checked); the targets' measured means are the committed
results.csv's.

    .venv/bin/python benchmarks/analyses/dwis_variants.py   # writes benchmarks/results/dwis_variants_<mission>.txt
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]  # the repository: this file is benchmarks/analyses/
sys.path.insert(0, str(ROOT))

from benchmarks import thesis_experiments as te  # noqa: E402
from benchmarks.analyses import p_k_replicates as pkr  # noqa: E402
from estimators import group_bootstrap_interval, within_spearman  # noqa: E402
from estimators._core import Neighbourhood  # noqa: E402
from optimizer.run_store import RunStore  # noqa: E402
from sim import derive_seeds  # noqa: E402
from sim.errors import PfsmError  # noqa: E402
from sim.fsm import parse_fsm  # noqa: E402

#: name -> dwis's options; each fixed before it saw any data (the module's docstring says when)
VARIANTS = {"dwis-w300": {"window": 300}, "dwis-credit": {"reward": "credit"}, "dwis-lower": {"impossible": "lower"},
            "dwis-w100": {"window": 100}, "dwis-strata": {"strata": 10}}
#: an operator ranking (OPERATOR_RANKINGS' rule) over a variant's column: name -> the variant
OPERATOR_VARIANTS = {"dwis-w100+op": "dwis-w100"}
#: name -> the first replicate it had not seen (per mission where they differ): its held-out test is on the
#: replicates from there on
HELD_OUT_FROM: dict[str, int | dict[str, int]] = {
    "dwis-w300": 0, "dwis-credit": 0, "dwis-lower": 3, "dwis-w100": 3,
    "dwis-w100+op": {"foraging": 4, "aggregation": 3, "shelter": 4},
    "dwis-strata": {"foraging": 5, "aggregation": 3, "shelter": 4}}
COMPARED = ("dwis", "dawis", "rdwis", "pdis")  # the D_WIS family and plain per-decision IS, from the CSV


def run_dir(runs_root: Path, seed: int, mission: str) -> Path:
    """Where a replicate's runs are: benchmarks/runs/thesis for --seed 0, thesis-seed<s> for the others."""
    return runs_root / ("thesis" if seed == 0 else f"thesis-seed{seed}") / "full" / mission


def stored_bases(mission: str, report: Path, runs_root: Path, pool: ProcessPoolExecutor | None = None):
    """Each base of a report's plan with its traces, read from the report's run directory (`run_dir`): a
    generator of (base, TraceSet). Missing base runs are re-simulated on `pool` (on the report's seeds: the
    simulator is deterministic); without one they are an error."""
    plan = json.loads((report / "plan.json").read_text())
    seed, scale = plan["config"]["seed"], te.Scale(**plan["config"]["scale"])
    store = RunStore(run_dir(runs_root, seed, mission), mission, scale.steps, scale.robots)
    try:
        seeds = derive_seeds(seed, scale.runs)
        m = te.Measurer(store, seeds, pool) if pool is not None else te.Measurer(store, seeds, None, None)
        m.ensure([b["fsm"] for b in plan["bases"]], True, f"{report.name} bases")
        for b in plan["bases"]:
            yield b, m.traces(b["fsm"])
    finally:
        store.close()


def predictions(mission: str, report: Path, runs_root: Path, pool: ProcessPoolExecutor,
                columns: dict[str, tuple[str, dict]], check: str = "dwis") -> list[dict]:
    """The report's rows, each with a <label>_pred for every label -> (estimator, options) of `columns`, and
    <check>_check_pred: `check` recomputed from the same traces, which must equal the committed <check>_pred."""
    rows = te.read_csv(report / "results.csv")
    by_target = {(r["base"], r["kind"], r["target"]): r for r in rows}  # target: its index in its kind
    for b, traces in stored_bases(mission, report, runs_root, pool):
        base = parse_fsm(b["fsm"], max_states=None)
        for kind in dict.fromkeys(t["kind"] for t in b["targets"]):
            nb = Neighbourhood(base, te.plan_variants([t for t in b["targets"] if t["kind"] == kind]), traces)
            for label, (name, options) in ((f"{check}_check", (check, {})), *columns.items()):
                for i, pred in enumerate(nb.estimate(name, **options)):
                    by_target[(b["name"], kind, i)][f"{label}_pred"] = pred.value
    check_col, committed = f"{check}_check_pred", f"{check}_pred"
    gaps = [abs(r[check_col] - r[committed]) / max(abs(r[committed]), 1e-12) for r in rows
            if not (np.isnan(r[committed]) and np.isnan(r[check_col]))]
    worst = max((math.inf if np.isnan(g) else g for g in gaps), default=0.0)
    if worst > 1e-5:  # results.csv holds 6 significant digits
        raise PfsmError(f"{report}: {check} recomputed from the traces differs from results.csv by {worst:.1e} "
                        f"(relative): not the report's traces")
    return rows


def variant_predictions(mission: str, report: Path, runs_root: Path, pool: ProcessPoolExecutor) -> list[dict]:
    """The report's rows, each with every D_WIS variant's <name>_pred."""
    return predictions(mission, report, runs_root, pool, {n: ("dwis", o) for n, o in VARIANTS.items()})


def within_spearmans(rows: list[dict], kind: str, names: Sequence[str]) -> dict[str, dict]:
    """Per name: base -> within-base Spearman of its <name>_pred against the measured means, on `kind`'s rows."""
    sel = [r for r in rows if r["kind"] == kind]
    groups = [r["base"] for r in sel]
    return {n: within_spearman(te._col(sel, "measured_mean"), te._col(sel, f"{n}_pred"), groups) for n in names}


def paired_differences(a: dict, b: dict) -> list[float]:
    """a less b over the bases where both are defined (two `within_spearmans` values)."""
    return [a[g] - b[g] for g in a if g in b]


def difference_cell(diff: list[float]) -> str:
    """A paired difference's mean, its 95% bootstrap interval over bases, and their count."""
    return (f"{te.fmt(np.mean(diff) if diff else math.nan)} {te._interval(group_bootstrap_interval(diff))} "
            f"over {len(diff)} bases")


def spearman_lines(rows: list[dict], names: tuple[str, ...], candidates: Sequence[str] = tuple(VARIANTS),
                   against: str = "dwis") -> list[str]:
    """Per kind: each ranking's mean within-base Spearman with its bootstrap interval over bases, and each
    candidate's difference from `against` paired over the same bases."""
    lines = []
    for kind in te.kinds_of(rows):
        values = within_spearmans(rows, kind, names)
        cells = []
        for n in names:
            v = list(values[n].values())
            cells.append(f"{n} {te.fmt(np.mean(v) if v else math.nan)} "
                         f"{te._interval(group_bootstrap_interval(v))} ({len(v)})")
        cells += [f"{v} less {against} {difference_cell(paired_differences(values[v], values[against]))}"
                  for v in candidates]
        lines.append(f"{kind:<12} " + "; ".join(cells))
    return lines


def p3_table(rows: list[dict]) -> list[dict[str, list[float]]]:
    """Per neighbourhood: every ranking's p_3, the variants' with them, in p_k_replicates' form."""
    return te.p_k_by_neighbourhood(rows, (pkr.K,), extra=tuple(VARIANTS), extra_operator=OPERATOR_VARIANTS)


def main(argv: list[str] | None = None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--missions", nargs="+", choices=te.MISSIONS, default=list(te.MISSIONS))
    ap.add_argument("--runs-root", type=Path, default=ROOT / "benchmarks/runs")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out-dir", type=Path, default=ROOT / "benchmarks/results",
                    help="writes dwis_variants_<mission>.txt there")
    args = ap.parse_args(argv)
    names = (*VARIANTS, *COMPARED)  # the rankings with a <name>_pred column
    ranked = (*VARIANTS, *OPERATOR_VARIANTS)  # the candidates, each set against COMPARED
    header = [f"Preregistered D_WIS variants against D_WIS ({datetime.date.today()}; "
             "benchmarks/analyses/dwis_variants.py; "
             f"held out from replicate {HELD_OUT_FROM}): "
             + ", ".join([*(f"{n} = dwis {o}" for n, o in VARIANTS.items()),
                          *(f"{n} = {v} with the operators' record where IS sees nothing"
                            for n, v in OPERATOR_VARIANTS.items())]), "",
             "Cells: share of the way from the random ranking to the perfect one of the mean p_3, in %, with its 95% "
             "percentile-bootstrap interval over neighbourhoods; differences paired over the same neighbourhoods.",
             ""]
    with ProcessPoolExecutor(args.workers) as pool:
        for mission in args.missions:
            started, lines = time.time(), list(header)
            replicates = [[{**r, "base": f"{r['base']}@{i}"} for r in variant_predictions(mission, d, args.runs_root,
                                                                                       pool)]
                          for i, d in enumerate(pkr.replicate_dirs(mission))]
            pooled = [r for rows in replicates for r in rows]
            lines.append(f"## {mission}: {len(replicates)} replicates, "
                         f"{len({r['base'] for r in pooled})} neighbourhoods")
            for label, rows in [*((f"replicate {i}", r) for i, r in enumerate(replicates)), ("pooled", pooled)]:
                per = p3_table(rows)
                cells = [f"{n} {pkr.cell(*pkr.paired_difference(per, n, 'random')).strip()}"
                         for n in (*ranked, *COMPARED)]
                lines.append(f"{label:<12} " + "; ".join(cells))
            per = p3_table(pooled)
            for v in ranked:
                lines += [f"- {v} less {other}, pooled: {pkr.gap_cell(per, v, other)}"
                          for other in (*COMPARED, *(["dwis+op"] if v in OPERATOR_VARIANTS else []))]
            harm = {n: pkr.false_gains(pooled, n) for n in names}
            lines.append(f"- Clearly harmful visible targets predicted as gains ({harm['dwis'][1]}): "
                         + ", ".join(f"{n} {te.fmt(100 * v, 0)} %" for n, (v, _) in harm.items()))
            lines += [f"- {v} against the target (50 % of the way): "
                      f"{pkr.verdict(*pkr.paired_difference(per, v, 'random'))}" for v in ranked]
            for v, first in HELD_OUT_FROM.items():
                first_unseen = first if isinstance(first, int) else first[mission]
                unseen = [r for rows in replicates[first_unseen:] for r in rows]
                if first_unseen == 0 or not unseen:
                    lines.append(f"- {v}: " + ("every replicate above is held out" if first_unseen == 0 else
                                               f"no replicate from {first_unseen} on yet, so no held-out test"))
                    continue
                held = p3_table(unseen)
                lines.append(f"- {v} held out (replicates {first_unseen}..{len(replicates) - 1}, "
                             f"{len({r['base'] for r in unseen})} neighbourhoods): "
                             f"{pkr.cell(*pkr.paired_difference(held, v, 'random')).strip()}; dwis there "
                             f"{pkr.cell(*pkr.paired_difference(held, 'dwis', 'random')).strip()}; less dwis "
                             f"{pkr.gap_cell(held, v)}; less dawis {pkr.gap_cell(held, v, 'dawis')}"
                             + (f"; less dwis+op {pkr.gap_cell(held, v, 'dwis+op')}" if v in OPERATOR_VARIANTS
                                else ""))
            lines.append("")
            prediction = ROOT / "docs/results" / f"prediction-{mission}"
            if (prediction / "results.csv").is_file():
                rows = variant_predictions(mission, prediction, args.runs_root, pool)
                lines += [f"### {mission} prediction experiment: within-base Spearman per kind, 95% bootstrap "
                          f"interval over bases (bases counted)", *spearman_lines(rows, names), ""]
            lines.append(f"Wall time {time.time() - started:.0f} s (re-simulated base runs included).")
            out = args.out_dir / f"dwis_variants_{mission}.txt"
            out.write_text("\n".join(lines) + "\n")
            print("\n".join(lines), flush=True)
    return args.out_dir


if __name__ == "__main__":
    try:
        main()
    except PfsmError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
