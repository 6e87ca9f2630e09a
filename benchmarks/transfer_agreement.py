"""Transfer to ARGoS: pfsm's mean score of every FSM in the transfer tables against ARGoS3 + AutoMoDe's.

Usage: python benchmarks/transfer_agreement.py [--reference DIR] [--runs 30] [--workers 2]

shared/reference/argos-scores/transfer_<m>.tsv (foraging, aggregation, shelter) hold FSMs found by
pfsm's searches, each run in ARGoS on seeds 1..30 in demiurge's reference scenarios (250 s). This
runs each on `--runs` pfsm seeds (derive_seeds(SEED_MASTER, runs); pfsm's seeds are not ARGoS's) and
reports per mission: the Spearman correlation of the means, the ratio ARGoS / pfsm (median, and of
the sums), the FSMs whose Welch t of the difference exceeds 2, and the sum of t^2 over the FSMs with
its chi-square p (what a simulator that differs from ARGoS only by noise gives: p uniform). Duplicate
FSMs (the same canonical text) count once.

The simulator's version (`sim.engine.SIMULATOR_VERSION`) is part of every record, so runs of an
older simulator are kept and never mixed in: each version writes its own report,
benchmarks/results/transfer_agreement_v<version>.txt. Resumable (records appended to
benchmarks/results/transfer_agreement.jsonl as each FSM completes).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

MISSIONS = ("foraging", "aggregation", "shelter")
SEED_MASTER = 12345
RESULTS = ROOT / "benchmarks" / "results"
DEFAULT_REFERENCE = ROOT.parent / "shared" / "reference" / "argos-scores"


def read_table(path: Path) -> list[dict]:
    """The rows of a transfer_<m>.tsv, one per distinct FSM (the first id of a duplicate kept)."""
    from sim.engine import canonical_fsm

    rows, seen = [], set()
    for line in path.read_text().splitlines():
        if not line.strip() or line.startswith("#") or line.startswith("id\t"):
            continue
        fid, arm, scenario, search_seed, pfsm_test, mean, std, n, per_seed, fsm = line.split("\t")
        canon = canonical_fsm(fsm)
        if canon in seen:
            continue
        seen.add(canon)
        rows.append({"id": fid, "arm": arm, "argos": np.array([float(v) for v in per_seed.split(",")]),
                     "fsm": canon})
    return rows


def _records(path: Path) -> dict[tuple, list[float]]:
    done = {}
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                r = json.loads(line)
            except json.JSONDecodeError:  # cut by a kill: simulated again
                continue
            done[(r["version"], r["mission"], r["fsm"], r["runs"])] = r["scores"]
    return done


def simulate_missing(reference: Path, runs: int, workers: int, store: Path) -> dict[tuple, list[float]]:
    from concurrent.futures import ProcessPoolExecutor

    from sim.engine import SIMULATOR_VERSION
    from sim.runner import derive_seeds, score_many

    done = _records(store)
    seeds = derive_seeds(SEED_MASTER, runs)
    with ProcessPoolExecutor(workers) as pool:
        for mission in MISSIONS:
            for row in read_table(reference / f"transfer_{mission}.tsv"):
                key = (SIMULATOR_VERSION, mission, row["fsm"], runs)
                if key in done:
                    continue
                scores = [float(v) for v in score_many([row["fsm"]], mission, seeds, executor=pool)[0]]
                with store.open("a") as fh:
                    fh.write(json.dumps({"version": SIMULATOR_VERSION, "mission": mission, "id": row["id"],
                                         "fsm": row["fsm"], "runs": runs, "scores": scores}) + "\n")
                done[key] = scores
                print(f"{mission} {row['id']}: pfsm {np.mean(scores):.4g}, ARGoS {row['argos'].mean():.4g}",
                      flush=True)
    return done


def report(reference: Path, runs: int, done: dict, version: int) -> str:
    from scipy import stats

    lines = [f"# pfsm (simulator version {version}) against ARGoS3 + AutoMoDe on the transfer tables: {runs} pfsm "
             f"runs per FSM (derive_seeds({SEED_MASTER}, {runs})), ARGoS seeds 1..30; 2500 steps",
             "# ratio = ARGoS mean / pfsm mean; t = Welch's t of (pfsm - ARGoS); sum t^2 ~ chi2(FSMs) when the "
             "simulators differ only by noise; ceiling: the Spearman two independent 30-seed measurements of ARGoS "
             "itself reach on these FSMs (its per-seed scores resampled twice)", ""]
    from benchmarks.chocolate_agreement import noise_ceiling

    summary = [f"{'mission':12s} {'FSMs':>5s} {'Spearman':>9s} {'ceiling (90 %)':>21s} {'median':>7s} {'sums':>6s} "
               f"{'|t|>2':>6s} {'sum t2':>7s} {'p':>8s}"]
    for mission in MISSIONS:
        rows = read_table(reference / f"transfer_{mission}.tsv")
        lines.append(f"## {mission}")
        lines.append(f"{'id':6s} {'arm':14s} {'ARGoS':>9s} {'pfsm':>9s} {'ratio':>7s} {'t':>7s}")
        a, p, t = [], [], []
        for row in rows:
            pf = np.asarray(done[(version, mission, row["fsm"], runs)])
            ar = row["argos"]
            se = math.sqrt(pf.var(ddof=1) / pf.size + ar.var(ddof=1) / ar.size)
            a.append(ar.mean())
            p.append(pf.mean())
            t.append((pf.mean() - ar.mean()) / se if se > 0 else 0.0)
            lines.append(f"{row['id']:6s} {row['arm']:14s} {ar.mean():9.4g} {pf.mean():9.4g} "
                         f"{ar.mean() / pf.mean() if pf.mean() else math.nan:7.3f} {t[-1]:+7.2f}")
        a, p, t = np.asarray(a), np.asarray(p), np.asarray(t)
        rho = float(stats.spearmanr(a, p).statistic)
        chi = float(np.sum(t ** 2))
        low, mid, high = noise_ceiling([row["argos"] for row in rows])
        summary.append(f"{mission:12s} {len(rows):5d} {rho:9.3f} {mid:7.3f} ({low:.2f}-{high:.2f}) "
                       f"{np.median(a / p):7.3f} {a.sum() / p.sum():6.3f} {int(np.sum(np.abs(t) > 2)):6d} {chi:7.1f} "
                       f"{stats.chi2.sf(chi, len(rows)):8.2g}")
        lines.append("")
    return "\n".join(lines[:3] + summary + [""] + lines[3:]) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reference", type=Path, default=DEFAULT_REFERENCE)
    ap.add_argument("--runs", type=int, default=30)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--report-version", type=int, help="only report the records of this (older) simulator version")
    args = ap.parse_args()
    from sim.engine import SIMULATOR_VERSION

    store = RESULTS / "transfer_agreement.jsonl"
    version = args.report_version or SIMULATOR_VERSION
    done = _records(store) if args.report_version else simulate_missing(args.reference, args.runs, args.workers, store)
    text = report(args.reference, args.runs, done, version)
    (RESULTS / f"transfer_agreement_v{version}.txt").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
