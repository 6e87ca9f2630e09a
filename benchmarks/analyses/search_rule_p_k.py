"""p_3(30) of the search's own ranking rules on the local-search replicates (issue 10, item 4).

The local-search reports rank a neighbourhood by each estimator's point prediction. `pfsm search` does
not: it ranks its visible candidates by fields of D_WIS's paired bootstrap of the predicted gain
(`estimators.improvement`): its first ranked slot by the probability of improvement, its second by the
width of the gain's interval (`--rank-by p-improve+spread`, chosen on the search benchmark's own data,
never on these reports). This script asks the reports' question of the rules the search uses: their
p_3(30) share of the way from the random ranking to the perfect one, per mission, pooled over the
replicates, and paired against the point prediction's.

Fixed before the first run (2026-12-24), with nothing else tried: the rules are RULES below, with the
search's defaults (200 resamples, bootstrap seed 0); a target whose traces hold no evidence (`flat`,
all its resamples' delta 0) gets each rule's neutral key (NEUTRAL): the point delta 0, as the
reports' `dwis` gives it the base's mean, a probability of 1/2, a width of 0. The primary test is
`p-improve+spread` against the 50 % target and against the point delta, paired. One change after the
first run, a correction: the flat targets, tied on every key, were taken in their index order (the
search's tie-break); they are now one group of ties broken at random in expectation, as `p_k` breaks
the reports' ties (`p_k_of_order`), which moved the primary rule's pooled share in foraging from 41 to
35 % (replicates 0-4), aggregation 7 to 1 %, shelter -34 to -34 %. Replicate 5 of foraging, simulated after it, is the
test neither version saw.

Two stages, so that the analysis needs no traces:

    .venv/bin/python benchmarks/analyses/search_rule_p_k.py --mission shelter          # both stages
    .venv/bin/python benchmarks/analyses/search_rule_p_k.py --mission shelter --from-csv

The first reads each replicate's plan.json and its bases' stored runs (`--runs-root`, default
benchmarks/runs: thesis/ for replicate 0, thesis-seed<N>/ for replicate N, as the reports' commands
wrote them), and appends one row per target to benchmarks/results/search_rule_<mission>.csv (a
replicate already there is skipped: resumable). The second joins that CSV with the reports'
results.csv and writes benchmarks/results/search_rule_<mission>.txt.
"""

from __future__ import annotations

import argparse
import csv
import datetime
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]  # the repository: this file is benchmarks/analyses/
sys.path.insert(0, str(ROOT))

from benchmarks import thesis_experiments as te  # noqa: E402
from benchmarks.analyses import dwis_variants as dv  # noqa: E402
from benchmarks.analyses import p_k_replicates as pr  # noqa: E402
from estimators.metrics import _random_top_k_weights  # noqa: E402
from optimizer.ranking import ranked_in_turns  # noqa: E402
from sim.errors import PfsmError  # noqa: E402
from sim.fsm import parse_fsm  # noqa: E402

FIELDS = ("replicate", "base", "target", "delta", "p_improve", "lower", "upper", "flat")
#: rule name -> the search's `--rank-by` keys (optimizer.config.RANK_BY), taken in turns when several
RULES = {"point": ["estimate"], "p-improve": ["p-improve"], "spread": ["spread"], "lcb": ["lcb"],
         "p-improve+spread": ["p-improve", "spread"]}
NEUTRAL = {"delta": 0.0, "p_improve": 0.5, "lower": 0.0, "upper": 0.0}  # a flat target's fields, for ranking
PRIMARY = "p-improve+spread"  # the search's default (optimizer.SearchConfig.rank_by)


def improvement_rows(report: Path, replicate: int, mission: str, runs_root: Path) -> list[dict]:
    """One row per target of the report's plan: D_WIS's `Improvement` fields over its base's stored runs."""
    from estimators import improvement

    out = []
    for b, traces in dv.stored_bases(mission, report, runs_root):
        variants = te.plan_variants([t for t in b["targets"] if t["kind"] == "neighbourhood"])
        imps = improvement("dwis", parse_fsm(b["fsm"], max_states=None), variants, traces)
        out += [{"replicate": replicate, "base": b["name"], "target": j, "delta": x.delta,
                 "p_improve": x.p_improve, "lower": x.lower, "upper": x.upper, "flat": int(x.flat)}
                for j, x in enumerate(imps)]
    return out


def csv_path(mission: str) -> Path:
    return ROOT / "benchmarks/results" / f"search_rule_{mission}.csv"


def compute(mission: str, runs_root: Path) -> Path:
    """Append every replicate not yet in the mission's CSV (each written whole, so a kill loses one at most)."""
    path = csv_path(mission)
    done = {int(r["replicate"]) for r in te.read_csv(path)} if path.exists() else set()
    for i, report in enumerate(pr.replicate_dirs(mission)):
        if i in done:
            continue
        rows = improvement_rows(report, i, mission, runs_root)
        new = not path.exists()
        with open(path, "a", newline="") as fh:
            w = csv.DictWriter(fh, FIELDS)
            if new:
                w.writeheader()
            w.writerows({k: (f"{v:.9g}" if isinstance(v, float) else v) for k, v in r.items()} for r in rows)
        print(f"{report.name}: {len(rows)} targets", file=sys.stderr, flush=True)
    return path


def joined(mission: str) -> list[dict]:
    """The reports' rows (`p_k_replicates.load`), each with its target's improvement fields (a flat target's
    NEUTRAL) and its `flat` flag."""
    reports = pr.replicate_dirs(mission)
    fields = {(int(r["replicate"]), r["base"], int(r["target"])): r for r in te.read_csv(csv_path(mission))}
    out = []
    for i, rows in enumerate(pr.load(reports)):
        for r in rows:
            key = (i, r["base_name"], int(r["target"]))
            if key not in fields:
                raise PfsmError(f"{csv_path(mission)} lacks target {key}: run without --from-csv first")
            f = fields[key]
            out.append({**r, **{k: (NEUTRAL[k] if f["flat"] else f[k]) for k in NEUTRAL}, "flat": bool(f["flat"])})
    return out


def p_k_of_order(j0: float, measured: np.ndarray, order: list[int], tied: np.ndarray, k: int) -> float:
    """`estimators.p_k` of a ranking given as an order, whose `tied` targets (the flat ones, equal on every key)
    are one group of ties: they fill the positions the order gives them in a random order, in expectation, as
    `p_k` breaks ties (the order's own tie-break among them, the index, would leak the targets' order)."""
    top = order[:k]
    fixed = [measured[i] for i in top if not tied[i]]
    best = max(fixed, default=-np.inf)
    r = sum(bool(tied[i]) for i in top)
    if r:
        group = np.sort(measured[tied])
        best = float(_random_top_k_weights(group.size, r) @ np.maximum(group, best))
    return (j0 - best) / j0


def p3_with_rules(rows: list[dict]) -> list[dict[str, list[float]]]:
    """`thesis_experiments.p_k_by_neighbourhood` at k = 3, each neighbourhood's dict with every rule of RULES
    added: its order as `optimizer.ranking.ranked_in_turns` takes the targets (the search's slots)."""
    per = te.p_k_by_neighbourhood(rows, (pr.K,))
    bases = [b for b in dict.fromkeys(r["base"] for r in rows)
             if next(r for r in rows if r["base"] == b)["base_mean"] > 0]  # as p_k_by_neighbourhood skips
    for d, base in zip(per, bases, strict=True):
        sel = [r for r in rows if r["base"] == base]
        J, tied = te._col(sel, "measured_mean"), np.array([r["flat"] for r in sel])
        for name, keys in RULES.items():
            order = ranked_in_turns(list(range(len(sel))), sel, keys)
            d[name] = [p_k_of_order(sel[0]["base_mean"], J, order, tied, pr.K)]
    return per


def report(mission: str) -> str:
    rows = joined(mission)
    names = ("dwis", *RULES)
    replicates = sorted({r["base"].rsplit("@", 1)[1] for r in rows}, key=int)
    per_rep = [p3_with_rules([r for r in rows if r["base"].endswith(f"@{i}")]) for i in replicates]
    pooled = p3_with_rules(rows)
    each, total = [pr.shares(p, names) for p in per_rep], pr.shares(pooled, names)
    flat = int(sum(r["flat"] for r in rows))
    hidden = int(te.invisible_to_is(rows).sum())
    point_vs_dwis = np.mean([abs(d["point"][0] - d["dwis"][0]) < 1e-12 for d in pooled])
    lines = [f"p_3(30) of the search's ranking rules, {mission} ({datetime.date.today()}; "
             f"benchmarks/analyses/search_rule_p_k.py, from benchmarks/results/search_rule_{mission}.csv and the "
             f"local-search reports' results.csv)", "",
             f"{len(pooled)} neighbourhoods over {len(replicates)} replicates; {len(rows)} targets, {flat} flat to "
             f"D_WIS's paired bootstrap ({hidden} invisible by the reports' test, dwis predicting the base's mean).",
             "Cells: share of the way from the random ranking to the perfect one of the mean p_3, in %, with its 95% "
             f"bootstrap interval over neighbourhoods. Target: at least {te.P3_TARGET:.0%}. `dwis` is the reports' "
             "column (point prediction); `point` the same ranking by the paired delta "
             f"(the same p_3 in {100 * point_vs_dwis:.0f} % of neighbourhoods).", ""]
    header = f"{'rule':<17} " + " ".join(f"{'replicate ' + i:<19}" for i in replicates) + " pooled"
    lines += [header, "-" * len(header)]
    for n in names:
        lines.append(f"{n:<17} " + " ".join(f"{pr.cell(*s[n]):<19}" for s in each) + " " + pr.cell(*total[n]))
    primary = total[PRIMARY]
    lines += ["", f"- Preregistered: {PRIMARY}, the search's default, pooled: {pr.cell(*primary).strip()}: "
                  f"{pr.verdict(*primary)}."]
    for n in RULES:
        if n != "point":
            lines.append(f"- {n} less the point delta, paired over the pooled neighbourhoods: "
                         f"{pr.gap_cell(pooled, n, 'point')}.")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mission", choices=te.MISSIONS, required=True)
    ap.add_argument("--runs-root", type=Path, default=ROOT / "benchmarks/runs")
    ap.add_argument("--from-csv", action="store_true", help="analyse the committed CSV only (no traces needed)")
    args = ap.parse_args(argv)
    if not args.from_csv:
        compute(args.mission, args.runs_root)
    elif not csv_path(args.mission).exists():
        raise PfsmError(f"{csv_path(args.mission)} does not exist: run without --from-csv first")
    text = report(args.mission)
    out = ROOT / "benchmarks/results" / f"search_rule_{args.mission}.txt"
    out.write_text(text)
    print(text, end="")
    return out


if __name__ == "__main__":
    try:
        main()
    except PfsmError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
