"""Two preregistered tests of the model family on removals (issue 10, item 3): the environment model given a
stand-in for position (`--test landmark`), then the time since the robot entered its state (`--test entry`).

The model (`estimators.model_based`) learns how the world answers each behaviour module in the environment
state x = (ground, neighbours, memory). That x holds no position, so a state's learned answer (how soon the
ground changes, how often a deposit follows) is its answer in the places the base's robots were when in it;
a removal moves robots into other states in other places, and the model transfers the old answers. On the
foraging elites' removals it ranks at -0.11 (within-base Spearman), against rdwis's 0.86
(docs/estimators.md, "The model family on removals"). The traces hold no position, but they do hold how
long ago a robot last stood on a non-gray floor (nest, source, spot, shelter): how far it has wandered
from the last landmark it saw. The option `age=20,100,400` adds that age, in four classes split at 20,
100 and 400 steps (2, 10 and 40 s: just left, about a metre away at the e-puck's speed, far), to x; the
back-off cells drop it, so a thin aged cell falls back to the plain model's answer.

Preregistered in the commit that added this file, before any value of it was computed on an experiment's
traces: `model-age` = `model age=20,100,400` and `wdr-age` = `wdr age=20,100,400`; no other edges are
tried. The test: within-base Spearman on every prediction experiment's removals (foraging, aggregation,
shelter: 8 bases each), paired over the bases against the plain `model` and `wdr` (entry_age="",
recomputed: the entry age is their default since it passed, and the reports' columns hold it). The
age *helps the model family on removals* if `model-age` less `model`, pooled over the three missions'
bases, has a 95 % bootstrap interval above 0; it *makes the model family useful there* only if it is
also not below `rdwis` (the best IS ranking of removals) paired the same way. The other kinds are shown to
see what the age costs elsewhere. The base traces come from each report's RunStore, re-simulated on the
report's seeds where missing; `dwis` recomputed from them must equal the committed dwis_pred.

The landmark age failed its test (benchmarks/results/model_age.txt: -0.07 [-0.18, 0.01] against `model`
on removals over 24 bases; it barely moves any prediction). Reading the failures again: AutoMoDe's
exploration resets its turn on every state entry, so an FSM whose transitions fire often (the elites' fixed
probabilities of 0.2 to 0.4 per step) walks straighter than each of its modules alone, and a removal that
changes how often robots re-enter changes that, which no environment state holds. The option
`entry_age=1,2,4,16` adds the steps since entry, in five classes (the entry step, the first checked step,
steps 2-3, 4-15, 16 on), to x; the chains reset it on every entry (`Chains.reset`), and the model learns
how the world answers each module at each age. In the synthetic world with a reward for fresh entries
(tests: `test_entry_age_learns_a_world_that_remembers_the_entry`) unit-width classes recover the truth and
coarser ones approach it. Preregistered in the commit that added this paragraph, after the landmark result
and before any value of it was computed on an experiment's traces: `model-entry` = `model
entry_age=1,2,4,16` (the test: as above, `model-entry` less `model` on removals pooled over the three
missions), and `wdr-entry` = `wdr entry_age=1,2,4,16`; no other edges are tried.

The entry age passed its test (benchmarks/results/model_entry_age.txt: `model-entry` less `model` on
removals +0.28 [0.04, 0.56] over 24 bases, and on behaviour changes, which importance sampling cannot see,
+0.22 [0.04, 0.48]). What a search would use it for is the neighbours D_WIS cannot see (the invisible
share, issue 10 item 4). `--local-search` scores that on every local-search replicate (foraging 5,
aggregation 3, shelter 4; none has had `model-entry` computed on it), by p_3(30) as p_k_replicates.py does:
`model-entry` against `model`, and `dwis+me` (`dwis` where importance sampling sees the target,
`model-entry`'s prediction where it does not) against `dwis` and `dwis+op` (the operators' record there,
the held-out winner so far); `dwis+m` (plain `model` where IS is blind) shows what the entry age adds.
Preregistered in the commit that added this paragraph, before any of it was computed: `dwis+me` is a
better invisible-share ranker than the operators' record if `dwis+me` less `dwis+op`, pooled over the
missions' 120 neighbourhoods, has a 95 % interval above 0.

    .venv/bin/python benchmarks/analyses/model_age.py --test landmark   # writes benchmarks/results/model_age.txt
    .venv/bin/python benchmarks/analyses/model_age.py --test entry      # writes benchmarks/results/model_entry_age.txt
    .venv/bin/python benchmarks/analyses/model_age.py --local-search    # writes model_entry_age_local_search.txt
"""

from __future__ import annotations

import argparse
import datetime
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]  # the repository: this file is benchmarks/analyses/
sys.path.insert(0, str(ROOT))

from benchmarks import thesis_experiments as te  # noqa: E402
from benchmarks.analyses import dwis_variants as dv  # noqa: E402
from benchmarks.analyses import p_k_replicates as pkr  # noqa: E402
from sim.errors import PfsmError  # noqa: E402

AGE, ENTRY_AGE = "20,100,400", "1,2,4,16"  # each fixed before any value was computed (the module's docstring)
TESTS = {  # test -> candidates (name -> the estimator and its options), their output
    "landmark": ({"model-age": ("model", {"age": AGE}), "wdr-age": ("wdr", {"age": AGE})}, "model_age.txt"),
    "entry": ({"model-entry": ("model", {"entry_age": ENTRY_AGE}), "wdr-entry": ("wdr", {"entry_age": ENTRY_AGE})},
              "model_entry_age.txt"),
}
COMPARED = ("model", "wdr", "dr", "rdwis", "ire", "dwis", "dawis")  # for comparison
# The model family as it was when these tests ran: the entry age became its default after them (2026-12-24), and
# the reports' model, dr and wdr columns hold it since, so the plain ones are recomputed (entry_age="").
PLAIN = {n: (n, {"entry_age": ""}) for n in ("model", "wdr", "dr")}


def with_blind_fill(rows: list[dict], name: str, fill: str) -> list[dict]:
    """Each row with <name>_pred: dwis's prediction where importance sampling sees the target, `fill`'s where
    it does not (`te.invisible_to_is`)."""
    blind = te.invisible_to_is(rows)
    return [{**r, f"{name}_pred": r[f"{fill}_pred"] if hidden else r["dwis_pred"]}
            for r, hidden in zip(rows, blind, strict=True)]


def local_search(missions: list[str], runs_root: Path, pool: ProcessPoolExecutor) -> list[str]:
    """p_3(30) of model-entry, dwis+me and their comparisons on every local-search replicate (see the module)."""
    entry = {"model-entry": TESTS["entry"][0]["model-entry"], "model": PLAIN["model"]}
    names = ("model-entry", "model", "dwis+me", "dwis+m", "dwis+op", "dwis", "dawis")
    pairs = (("model-entry", "model"), ("dwis+me", "dwis+op"), ("dwis+me", "dwis"), ("dwis+me", "dwis+m"),
             ("dwis+m", "dwis"))
    lines: list[str] = []
    pooled: list[dict[str, list[float]]] = []  # every mission's neighbourhoods
    for mission in missions:
        t0, replicates = time.time(), []
        for i, report in enumerate(pkr.replicate_dirs(mission)):
            rows = dv.predictions(mission, report, runs_root, pool, entry, check="dwis")
            rows = with_blind_fill(with_blind_fill(rows, "dwis+me", "model-entry"), "dwis+m", "model")
            replicates.append([{**r, "base": f"{r['base']}@{mission}@{i}", "base_name": r["base"]} for r in rows])
        # the operators' record is cross-fitted within a mission (its gains are relative, per operator)
        per = te.p_k_by_neighbourhood([r for rep in replicates for r in rep], (pkr.K,),
                                      extra=("model-entry", "dwis+me", "dwis+m"))
        pooled += per
        lines.append(f"## {mission}: {len(replicates)} replicates, {len(per)} neighbourhoods "
                     f"({time.time() - t0:.0f} s)")
        lines.append("p_3 share: " + "; ".join(f"{n} {pkr.cell(*pkr.paired_difference(per, n, 'random')).strip()}"
                                               for n in names))
        lines += [f"- {a} less {b}: {pkr.gap_cell(per, a, b)}" for a, b in pairs]
        lines.append("")
        print("\n".join(lines[-8:]), flush=True)
    per = pooled
    lines.append(f"## Pooled over {', '.join(missions)}: {len(per)} neighbourhoods")
    lines.append("p_3 share: " + "; ".join(f"{n} {pkr.cell(*pkr.paired_difference(per, n, 'random')).strip()}"
                                           for n in names))
    lines += [f"- {a} less {b}: {pkr.gap_cell(per, a, b)}" for a, b in pairs]
    return lines


def main(argv: list[str] | None = None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--missions", nargs="+", choices=te.MISSIONS, default=list(te.MISSIONS))
    ap.add_argument("--runs-root", type=Path, default=ROOT / "benchmarks/runs")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--test", choices=list(TESTS), default="entry")
    ap.add_argument("--local-search", action="store_true",
                    help="the entry age as the invisible share's ranker, on the local-search replicates")
    ap.add_argument("--out", type=Path, help="default benchmarks/results/<the test's file>")
    args = ap.parse_args(argv)
    if args.local_search:
        out = args.out or ROOT / "benchmarks/results/model_entry_age_local_search.txt"
        started = time.time()
        with ProcessPoolExecutor(args.workers) as pool:
            lines = local_search(args.missions, args.runs_root, pool)
        header = [f"model entry_age={ENTRY_AGE} as the invisible share's ranker (issue 10; {datetime.date.today()}; "
                  "benchmarks/analyses/model_age.py --local-search): p_3(30) as a share of the way from the random "
                  "ranking to the perfect one, in %, 95% percentile-bootstrap interval over neighbourhoods; "
                  "differences paired over the same neighbourhoods.", ""]
        out.write_text("\n".join([*header, *lines, "", f"Wall time {time.time() - started:.0f} s."]) + "\n")
        return out
    candidates, filename = TESTS[args.test]
    against = {n: e for n, (e, _) in candidates.items()}
    model_candidate = next(n for n, e in against.items() if e == "model")
    out = args.out or ROOT / "benchmarks/results" / filename
    started = time.time()
    lines = [f"The model family with an age class (issue 10, item 3, test {args.test!r}; {datetime.date.today()}; "
             "benchmarks/analyses/model_age.py): "
             + ", ".join(f"{n} = {e} " + " ".join(f"{k}={v}" for k, v in o.items())
                         for n, (e, o) in candidates.items()),
             "", "Within-base Spearman per kind, 95% percentile-bootstrap interval over bases (bases counted); "
             "differences paired over the same bases; NSE medians.", ""]
    names = (*candidates, *COMPARED)
    pooled: dict[str, list[float]] = {}
    with ProcessPoolExecutor(args.workers) as pool:
        for mission in args.missions:
            report = ROOT / "docs/results" / f"prediction-{mission}"
            t0 = time.time()
            rows = dv.predictions(mission, report, args.runs_root, pool, {**candidates, **PLAIN}, check="dwis")
            lines.append(f"## {mission}: {len({r['base'] for r in rows})} bases ({time.time() - t0:.0f} s)")
            lines += dv.spearman_lines(rows, names, candidates=(), against="model")
            for kind in te.kinds_of(rows):
                values, cells = dv.within_spearmans(rows, kind, names), []
                for cand, base in (*against.items(), (model_candidate, "rdwis"), (model_candidate, "ire")):
                    diff = dv.paired_differences(values[cand], values[base])
                    cells.append(f"{cand} less {base} {dv.difference_cell(diff)}")
                    pooled.setdefault(f"{kind}: {cand} less {base}", []).extend(diff)
                lines.append(f"- {kind}: " + "; ".join(cells))
            for kind in te.kinds_of(rows):
                sel = [r for r in rows if r["kind"] == kind]
                lines.append(f"- NSE median, {kind}: " + ", ".join(f"{n} {te.fmt(te.nse_median(sel, n))}"
                                                                   for n in names))
            lines.append("")
            print("\n".join(lines[-12:]), flush=True)
    lines.append(f"## Pooled over {', '.join(args.missions)}")
    lines += [f"- {label}: {dv.difference_cell(diff)}" for label, diff in pooled.items()]
    lines += ["", f"Wall time {time.time() - started:.0f} s (re-simulated base runs included)."]
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines), flush=True)
    return out


if __name__ == "__main__":
    try:
        main()
    except PfsmError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
