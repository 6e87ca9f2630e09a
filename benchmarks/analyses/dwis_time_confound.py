"""Why D_WIS reads shelter's harmful changes as gains: the time confound of its weights (issue 10).

D_WIS (the thesis's Algorithm 1) weights the discounted return g of a record at step t by the product of
the robot's decision ratios from t to the episode's end, and self-normalises the weights within each
(run, state) group. An early record's product has more factors than a late one's; under any real change
the base's decisions' products shrink with their length, so the normalised weights move each group's
mean toward its later records, whatever the change does. Whether that reads as a gain or a loss depends
on how the return moves with time in the base's own runs. For every base of the chosen local-search
replicates this script measures, from the stored traces (no simulation):

- within each (run, state) group of at least MIN_RECORDS records, Spearman's correlation of g with t;
- per target D_WIS sees (not `flat`: its prediction differs from the base's), the weighted mean record
  time less the unweighted one (the shift), with D_WIS's weights and with `window=100`'s;
- across those targets, Spearman's correlation of the shift with D_WIS's predicted relative gain
  (dwis_pred / base mean - 1, from the committed results.csv), and the shift among the clearly harmful
  targets D_WIS predicts as gains (`p_k_replicates.false_gains`' definition).

    .venv/bin/python benchmarks/analyses/dwis_time_confound.py                 # every replicate of each mission
    .venv/bin/python benchmarks/analyses/dwis_time_confound.py --replicates 0  # the first only

Writes benchmarks/results/dwis_time_confound_<mission>.txt, and its per-target values beside it (.csv). The base
runs come from each report's run directory (`dwis_variants.run_dir`); a missing run is an error
(re-simulate it with the report's command).
"""

from __future__ import annotations

import argparse
import csv
import datetime
import sys
import time
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

ROOT = Path(__file__).resolve().parents[2]  # the repository: this file is benchmarks/analyses/
sys.path.insert(0, str(ROOT))

from benchmarks import thesis_experiments as te  # noqa: E402
from benchmarks.analyses import dwis_variants as dv  # noqa: E402
from benchmarks.analyses import p_k_replicates as pr  # noqa: E402
from estimators import Neighbourhood  # noqa: E402
from estimators.seed import _dwis_records, _record_forward_weights, _record_log_weights  # noqa: E402
from sim.errors import PfsmError  # noqa: E402
from sim.fsm import parse_fsm  # noqa: E402

GAMMA, WINDOW, MIN_RECORDS, MIN_PAIRS = 0.99, 100, 10, 4
CSV_FIELDS = ("mission", "base", "target", "label", "base_mean", "measured_mean", "measured_se", "dwis_pred", "trend",
              "shift", "shift_window")


def time_shift(lw: np.ndarray, t: np.ndarray, starts: np.ndarray, sizes: np.ndarray) -> float:
    """Per target (columns of lw): the weighted mean record time less the unweighted one, within each (run,
    state) group with some weight, averaged with the groups' record counts; in steps."""
    best = np.max(lw, axis=0, initial=-np.inf)
    w = np.exp(lw - np.where(np.isfinite(best), best, 0.0))
    sw, swt = np.add.reduceat(w, starts, axis=0), np.add.reduceat(w * t[:, None], starts, axis=0)
    mean_t = (np.add.reduceat(t, starts) / sizes)[:, None]
    ok = sw > 0
    n = np.where(ok, sizes[:, None], 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        shift = np.where(ok, swt / np.where(ok, sw, 1) - mean_t, 0.0)
    return np.where(n.sum(axis=0) > 0, (shift * n).sum(axis=0) / np.maximum(n.sum(axis=0), 1), np.nan)


def base_rows(mission: str, replicate: int, report: Path, runs_root: Path) -> tuple[list[float], list[dict]]:
    """(every group's Spearman of g with t, one row per target with the shifts) over the report's bases."""
    results = te.read_csv(report / "results.csv")
    correlations, out = [], []
    for b, traces in dv.stored_bases(mission, report, runs_root):
        ts = [t for t in b["targets"] if t["kind"] == "neighbourhood"]
        nb = Neighbourhood(parse_fsm(b["fsm"], max_states=None), te.plan_variants(ts), traces)
        rec = _dwis_records(nb, GAMMA, "swarm")
        t, g, starts, sizes = rec["rec_t"].astype(np.float64), rec["g"], rec["starts"], rec["sizes"]
        group = [(spearmanr(t[s:s + n], g[s:s + n])[0], n) for s, n in zip(starts, sizes, strict=True)
                 if n >= MIN_RECORDS and np.ptp(g[s:s + n]) > 0]
        correlations += [c for c, _ in group]
        trend = float(np.average([c for c, _ in group], weights=[n for _, n in group])) if group else np.nan
        cols = slice(0, len(ts))
        full = time_shift(_record_log_weights(nb, rec, "automode", cols), t, starts, sizes)
        windowed = time_shift(_record_forward_weights(nb, rec, "automode", cols, WINDOW, "drop", GAMMA)[0], t,
                              starts, sizes)
        rows = {int(r["target"]): r for r in results if r["base"] == b["name"]}
        out += [{**rows[j], "shift": full[j], "shift_window": windowed[j], "replicate": replicate,
                 "trend": trend} for j in range(len(ts))]
    return correlations, out


def quartiles(x, digits: int = 0) -> str:
    """Median [quartiles] of x ("none" if empty)."""
    if not len(x):
        return "none"
    q = np.nanpercentile(np.asarray(x, dtype=np.float64), [25, 50, 75])
    return f"{q[1]:+.{digits}f} [{q[0]:+.{digits}f}, {q[2]:+.{digits}f}]"


def spearman(x, y) -> float:
    """Spearman's correlation over the pairs where both are finite (nan with fewer than MIN_PAIRS)."""
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    ok = np.isfinite(x) & np.isfinite(y)
    return float(spearmanr(x[ok], y[ok])[0]) if ok.sum() >= MIN_PAIRS and np.ptp(x[ok]) > 0 else np.nan


def mission_lines(mission: str, correlations: list[float], rows: list[dict], T: int) -> list[str]:
    seen = [r for r in pr.seen_by_is(rows) if np.isfinite(r["dwis_pred"])]
    gain = [r["dwis_pred"] / r["base_mean"] - 1 for r in seen]
    harmful = pr.clearly_harmful(seen)
    false = [r for r in harmful if r["dwis_pred"] > r["base_mean"]]
    bases = {}
    for r, x in zip(seen, gain, strict=True):
        bases.setdefault(r["base"], (r["trend"], [], []))[1].append(r["shift"])
        bases[r["base"]][2].append(x)
    per_base = [(trend, spearman(shift, x)) for trend, shift, x in bases.values()]
    per_base = [(a, b) for a, b in per_base if np.isfinite(a) and np.isfinite(b)]
    agree = sum(np.sign(a) == np.sign(b) for a, b in per_base)
    rising = {b for b, (trend, _, _) in bases.items() if trend > 0}
    return [f"## {mission}: {len({r['base'] for r in rows})} bases, {len(seen)} targets D_WIS sees",
            f"- Spearman of the return g with the record's step t within a (run, state) group, median "
            f"[quartiles] over {len(correlations)} groups: {quartiles(correlations, 2)}; a base's trend (the "
            f"groups' mean, weighted by their records), median [quartiles] over bases: "
            f"{quartiles([v[0] for v in bases.values()], 2)}, rising in {len(rising)} of {len(bases)}",
            f"- weighted less unweighted mean record time, steps of {T}, median [quartiles]: D_WIS "
            f"{quartiles([r['shift'] for r in seen])}; window={WINDOW} {quartiles([r['shift_window'] for r in seen])}",
            f"- Spearman of that shift with D_WIS's predicted relative gain: over all the targets "
            f"{spearman([r['shift'] for r in seen], gain):+.2f} (with the measured relative gain: "
            f"{spearman([r['shift'] for r in seen], [r['measured_mean'] / r['base_mean'] - 1 for r in seen]):+.2f})"
            f"; within a base, median [quartiles] over "
            f"{len(per_base)} bases {quartiles([b for _, b in per_base], 2)}, of the base's trend's sign in "
            f"{agree} of them; across bases, Spearman of the base's trend with it "
            f"{spearman([a for a, _ in per_base], [b for _, b in per_base]):+.2f}",
            f"- clearly harmful targets D_WIS sees: {len(harmful)}; predicted as gains: {len(false)} "
            f"({100 * len(false) / max(len(harmful), 1):.0f} %), their shift {quartiles([r['shift'] for r in false])}"
            f", {sum(r['base'] in rising for r in false)} of them on bases whose return rises with time (of "
            f"{sum(r['base'] in rising for r in harmful)} harmful there); changes of the initial state among them "
            f"(D_WIS's forward products see the initial state at t = 0 only): "
            f"{sum(te.operator_of_row(r) == 'change_initial_state' for r in false)}", ""]


def main(argv: list[str] | None = None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--missions", nargs="+", choices=te.MISSIONS, default=list(te.MISSIONS))
    ap.add_argument("--replicates", nargs="+", type=int, help="default: every replicate of the mission")
    ap.add_argument("--runs-root", type=Path, default=ROOT / "benchmarks/runs")
    ap.add_argument("--out-dir", type=Path, default=ROOT / "benchmarks/results",
                    help="writes dwis_time_confound_<mission>.txt and .csv there")
    args = ap.parse_args(argv)
    for mission in args.missions:
        started, dirs = time.time(), pr.replicate_dirs(mission)
        chosen = args.replicates if args.replicates is not None else list(range(len(dirs)))
        correlations, rows = [], []
        for i in chosen:
            if i >= len(dirs):
                raise PfsmError(f"{mission} has {len(dirs)} local-search replicates, not {i + 1}")
            c, r = base_rows(mission, i, dirs[i], args.runs_root)
            correlations += c
            rows += [{**x, "base": f"{x['base']}@{i}"} for x in r]
        out = args.out_dir / f"dwis_time_confound_{mission}.txt"
        lines = [f"D_WIS's time confound, {mission} ({datetime.date.today()}; "
                 "benchmarks/analyses/dwis_time_confound.py; "
                 f"local-search replicates {chosen}; gamma {GAMMA}; no simulation)", "",
                 *mission_lines(mission, correlations, rows, te.SCALES["full"].steps),
                 f"Wall time {time.time() - started:.0f} s. Per target: {out.with_suffix('.csv').name}."]
        out.write_text("\n".join(lines) + "\n")
        with open(out.with_suffix(".csv"), "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(CSV_FIELDS)
            w.writerows([mission if k == "mission" else r[k] for k in CSV_FIELDS] for r in rows)
        print("\n".join(lines), flush=True)
    return args.out_dir


if __name__ == "__main__":
    try:
        main()
    except PfsmError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
