"""D_WIS with each record weighted by its next L decisions only (`dwis window=L`) against D_WIS, on every
local-search replicate's neighbourhoods (issue 10: why D_WIS ranks shelter's neighbours worse than random).

D_WIS (the thesis's Algorithm 1, as the reference defines it) weights the discounted return g_t of a rewarded
step by the likelihood ratio of every decision from t to the episode's end, some 2,500 steps, while g_t itself
fades within a few hundred (gamma = 0.99). The decisions after the return has faded leave its expectation
unchanged, so in their ratio they only add variance, and with self-normalised weights a heavy-tailed weight
can turn a harmful change into a predicted gain (benchmarks/p_k_replicates.py's false gains: shelter dwis
22 %, dawis 7 %). `dwis window=L` keeps the ratios of decisions t .. t+L-1 only: biased, as a truncated
window is, where a decision more than L steps before a reward changes it.

Preregistered: L = WINDOW = 300 (gamma^300 = 0.049, the first L at which the return's remaining weight is
below 5 %), fixed from gamma before any replicate was scored with it; no other L is tried here. Every
replicate is therefore held out. The base traces come from each replicate's run directory (its RunStore),
re-simulated on the replicate's seeds where it is missing (10 bases x 30 runs a replicate; the simulator
is deterministic, and `dwis` recomputed from them must equal the committed dwis_pred, which is checked);
the targets' measured means are the committed results.csv's.

    .venv/bin/python benchmarks/dwis_window.py              # every mission; writes benchmarks/results/dwis_window.txt
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks import p_k_replicates as pkr  # noqa: E402
from benchmarks import thesis_experiments as te  # noqa: E402
from estimators import p_k, p_k_perfect, p_k_random  # noqa: E402
from estimators._core import Neighbourhood  # noqa: E402
from optimizer.search import RunStore  # noqa: E402
from sim import derive_seeds  # noqa: E402
from sim.errors import PfsmError  # noqa: E402
from sim.fsm import Variant, parse_fsm  # noqa: E402

WINDOW = 300
NAME = f"dwis-w{WINDOW}"
COMPARED = ("dwis", "dawis", "rdwis", "pdis")  # the D_WIS family and plain per-decision IS, from the CSV


def run_dir(runs_root: Path, seed: int, mission: str) -> Path:
    """Where a replicate's runs are: benchmarks/runs/thesis for --seed 0, thesis-seed<s> for the others."""
    return runs_root / ("thesis" if seed == 0 else f"thesis-seed{seed}") / "full" / mission


def windowed_predictions(mission: str, report: Path, runs_root: Path, pool: ProcessPoolExecutor) -> list[dict]:
    """The replicate's rows, each with NAME_pred (and dwis_check_pred, dwis recomputed from the same traces)."""
    plan = json.loads((report / "plan.json").read_text())
    seed, scale = plan["config"]["seed"], te.SCALES["full"]
    store = RunStore(run_dir(runs_root, seed, mission), mission, scale.steps, scale.robots)
    try:
        m = te.Measurer(store, derive_seeds(seed, scale.runs), pool)
        m.ensure([b["fsm"] for b in plan["bases"]], True, f"{report.name} bases")
        rows = te.read_csv(report / "results.csv")
        by_target = {(r["base"], r["target"]): r for r in rows}  # the target's index in its base's neighbourhood
        for b in plan["bases"]:
            ts = [t for t in b["targets"] if t["kind"] == "neighbourhood"]
            nb = Neighbourhood(parse_fsm(b["fsm"], max_states=None),
                               [Variant(parse_fsm(t["fsm"], max_states=None), tuple(t["state_map"]), t["label"])
                                for t in ts], m.traces(b["fsm"]))
            for label, options in (("dwis_check", {}), (NAME, {"window": WINDOW})):
                for i, pred in enumerate(nb.estimate("dwis", **options)):
                    by_target[(b["name"], i)][f"{label}_pred"] = pred.value
    finally:
        store.close()
    return rows


def p3_table(rows: list[dict], names: tuple[str, ...]) -> list[dict[str, list[float]]]:
    """Per neighbourhood: random, perfect and each ranking's p_3, in p_k_replicates' form."""
    out = []
    for base in dict.fromkeys(r["base"] for r in rows):
        sel = [r for r in rows if r["base"] == base]
        j0, J = sel[0]["base_mean"], np.array([r["measured_mean"] for r in sel])
        if not j0 > 0:
            continue
        per = {"random": [p_k_random(j0, J, pkr.K)], "perfect": [p_k_perfect(j0, J, pkr.K)]}
        for n in names:
            P = np.array([r[f"{n}_pred"] for r in sel])
            per[n] = [p_k(j0, J, np.where(np.isnan(P), -np.inf, P), pkr.K)]  # undefined ranks last, as in te
        out.append(per)
    return out


def main(argv: list[str] | None = None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--missions", nargs="+", choices=te.MISSIONS, default=list(te.MISSIONS))
    ap.add_argument("--runs-root", type=Path, default=ROOT / "benchmarks/runs")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks/results/dwis_window.txt")
    args = ap.parse_args(argv)
    started = time.time()
    names = (NAME, *COMPARED)
    lines = [f"D_WIS with a {WINDOW}-decision weight window against D_WIS, p_3(30) ({datetime.date.today()}; "
             f"benchmarks/dwis_window.py; window preregistered, every replicate held out)", "",
             "Cells: share of the way from the random ranking to the perfect one of the mean p_3, in %, with its 95% "
             "percentile-bootstrap interval over neighbourhoods; differences paired over the same neighbourhoods.",
             ""]
    with ProcessPoolExecutor(args.workers) as pool:
        for mission in args.missions:
            replicates = []
            for i, d in enumerate(pkr.replicate_dirs(mission)):
                rows = windowed_predictions(mission, d, args.runs_root, pool)
                check = max(abs(r["dwis_check_pred"] - r["dwis_pred"]) / max(abs(r["dwis_pred"]), 1e-12)
                            for r in rows)
                if check > 1e-9:
                    raise PfsmError(f"{d}: dwis recomputed from the traces differs from results.csv by {check:.1e} "
                                    f"(relative): not the replicate's traces")
                replicates.append([{**r, "base": f"{r['base']}@{i}"} for r in rows])
            pooled = [r for rows in replicates for r in rows]
            lines.append(f"## {mission}: {len(replicates)} replicates, "
                         f"{len({r['base'] for r in pooled})} neighbourhoods")
            for label, rows in [*((f"replicate {i}", r) for i, r in enumerate(replicates)), ("pooled", pooled)]:
                per = p3_table(rows, names)
                cells = [f"{n} {pkr.cell(*pkr.paired_difference(per, n, 'random')).strip()}" for n in names]
                lines.append(f"{label:<12} " + "; ".join(cells))
            per = p3_table(pooled, names)
            for other in COMPARED:
                lines.append(f"- {NAME} less {other}, pooled: {pkr.gap_cell(per, NAME, other)}")
            harm = {n: pkr.false_gains(pooled, n) for n in (NAME, *COMPARED)}
            lines.append(f"- Clearly harmful visible targets predicted as gains ({harm['dwis'][1]}): "
                         + ", ".join(f"{n} {te.fmt(100 * v, 0)} %" for n, (v, _) in harm.items()))
            share = pkr.paired_difference(per, NAME, "random")
            lines += [f"- {NAME} against the target (50 % of the way): {pkr.verdict(*share)}", ""]
            print("\n".join(lines[-8:]), flush=True)
    lines.append(f"Wall time {time.time() - started:.0f} s (re-simulated base runs included).")
    args.out.write_text("\n".join(lines) + "\n")
    return args.out


if __name__ == "__main__":
    try:
        main()
    except PfsmError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
