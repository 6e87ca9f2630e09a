"""Agreement with ARGoS3 + AutoMoDe in the Chocolate missions: pfsm's mean score of each reference FSM
against the ARGoS mean of the same FSM (shared/reference/argos-scores/chocolate_<m>.tsv, seeds 1..30).

Usage: python benchmarks/chocolate_agreement.py [--reference DIR] [--runs 30] [--workers 2]

Each FSM runs on `--runs` pfsm seeds (derive_seeds(SEED_MASTER, runs): pfsm's seeds are not ARGoS's,
so only the means can agree). Per mission: the Spearman correlation of the means over the FSMs,
the ratio of the ARGoS mean to pfsm's (median over the FSMs, and of the sums), and for each FSM
Welch's t of the difference. The target (issue 40): Spearman >= 0.9 and ratios within 0.9-1.1 in
AAC, LCN and SPC. CFA's ARGoS scores are the loop function's bug (about 250 for anything), so CFA's
pfsm means are listed for the record and its objective is checked by known answers
(tests/test_chocolate_missions.py).

Resumable: each FSM's pfsm scores are appended to benchmarks/results/chocolate_agreement.jsonl as
they complete, and a rerun simulates only what is missing; each record names the simulator version
that made it, and only the current version's are read. Writes chocolate_agreement.txt and the figure
docs/img/chocolate_agreement.png (the report of version 1, before the proximity rays moved to ARGoS's
ring, is kept as chocolate_agreement_v1.txt).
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

from sim.version import SIMULATOR_VERSION  # noqa: E402

MISSIONS = ("aac", "cfa", "lcn", "spc")
COMPARED = ("aac", "lcn", "spc")  # CFA's reference scores are the upstream bug's constant
SEED_MASTER = 40
RESULTS = ROOT / "benchmarks" / "results"
DEFAULT_REFERENCE = ROOT.parent / "shared" / "reference" / "argos-scores"


def read_reference(path: Path) -> list[dict]:
    """The rows of a chocolate_<m>.tsv: id, ARGoS mean, std, per-seed scores, FSM."""
    rows = []
    for line in path.read_text().splitlines():
        if not line.strip() or line.startswith("#") or line.startswith("id\t"):
            continue
        fid, mean, std, n, per_seed, fsm = line.split("\t")
        rows.append({"id": fid, "argos_mean": float(mean), "argos_std": float(std), "n": int(n),
                     "argos": [float(v) for v in per_seed.split(",")], "fsm": fsm})
    return rows


def _done(path: Path) -> dict[tuple[str, str, int], dict]:
    done = {}
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:  # a line cut by a kill: simulated again
                continue
            if rec.get("version", 1) == SIMULATOR_VERSION:  # another simulator's runs are kept, not mixed in
                done[(rec["mission"], rec["id"], rec["runs"])] = rec
    return done


def simulate_missing(reference: Path, runs: int, workers: int, store: Path,
                     missions: tuple[str, ...] = MISSIONS) -> dict[tuple[str, str, int], dict]:
    from concurrent.futures import ProcessPoolExecutor

    from sim.missions import get_mission
    from sim.runner import derive_seeds, score_many

    done = _done(store)
    seeds = derive_seeds(SEED_MASTER, runs)
    with ProcessPoolExecutor(workers) as pool:
        for mission in missions:
            score = get_mission(mission).score
            for row in read_reference(reference / f"chocolate_{mission}.tsv"):
                if (mission, row["id"], runs) in done:
                    continue
                objective = score_many([row["fsm"]], mission, seeds, executor=pool)[0]
                rec = {"version": SIMULATOR_VERSION, "mission": mission, "id": row["id"], "runs": runs,
                       "fsm": row["fsm"], "pfsm": [score(float(v)) for v in objective]}
                with store.open("a") as fh:
                    fh.write(json.dumps(rec) + "\n")
                done[(mission, row["id"], runs)] = rec
                print(f"{mission} {row['id']}: pfsm {np.mean(rec['pfsm']):.4g}, ARGoS {row['argos_mean']:.4g}",
                      flush=True)
    return done


def _welch(a: np.ndarray, b: np.ndarray) -> float:
    se = math.sqrt(a.var(ddof=1) / len(a) + b.var(ddof=1) / len(b))
    return (a.mean() - b.mean()) / se if se > 0 else (0.0 if a.mean() == b.mean() else math.inf)


def noise_ceiling(per_seed: list[np.ndarray], draws: int = 2000) -> tuple[float, float, float]:
    """The Spearman correlation a simulator identical to ARGoS would reach on these FSMs: two bootstrap resamples
    of each FSM's per-seed scores stand for two independent measurements; (5 %, median, 95 %) over the draws."""
    from scipy import stats

    rng = np.random.default_rng(0)
    rhos = []
    for _ in range(draws):
        one = [rng.choice(s, s.size).mean() for s in per_seed]
        two = [rng.choice(s, s.size).mean() for s in per_seed]
        rho = stats.spearmanr(one, two).statistic
        rhos.append(0.0 if np.isnan(rho) else rho)
    return tuple(float(q) for q in np.quantile(rhos, [0.05, 0.5, 0.95]))


def report(reference: Path, runs: int, done: dict) -> tuple[str, dict]:
    from scipy import stats

    lines = [f"# pfsm (simulator version {SIMULATOR_VERSION}) against ARGoS3 + AutoMoDe in the Chocolate missions: "
             f"{runs} pfsm runs per FSM "
             f"(derive_seeds({SEED_MASTER}, {runs})), ARGoS seeds 1..30; 1200 steps",
             "# ratio = ARGoS mean / pfsm mean; t = Welch's t of (pfsm - ARGoS); SPC is minimised (scores as ARGoS "
             "prints them)", ""]
    table = {}
    for mission in MISSIONS:
        rows = read_reference(reference / f"chocolate_{mission}.tsv")
        lines.append(f"## {mission}" + ("" if mission in COMPARED else
                                       " (ARGoS's scores are the upstream bug's constant: not compared)"))
        lines.append(f"{'id':24s} {'ARGoS':>10s} {'pfsm':>10s} {'ratio':>7s} {'t':>7s}")
        a_means, p_means = [], []
        for row in rows:
            pf = np.asarray(done[(mission, row["id"], runs)]["pfsm"])
            ar = np.asarray(row["argos"])
            a_means.append(ar.mean())
            p_means.append(pf.mean())
            ratio = ar.mean() / pf.mean() if pf.mean() else math.nan
            lines.append(f"{row['id']:24s} {ar.mean():10.4g} {pf.mean():10.4g} {ratio:7.3f} {_welch(pf, ar):+7.2f}")
        a, p = np.asarray(a_means), np.asarray(p_means)
        if mission in COMPARED:
            rho = float(stats.spearmanr(a, p).statistic)
            ratios = a / p
            ceiling = noise_ceiling([np.asarray(r["argos"]) for r in rows])
            low = int(np.sum(p < a))
            sign_p = float(stats.binomtest(low, len(rows)).pvalue)
            summary = {"fsms": len(rows), "spearman": rho, "median_ratio": float(np.median(ratios)),
                       "ratio_of_sums": float(a.sum() / p.sum()), "min_ratio": float(ratios.min()),
                       "max_ratio": float(ratios.max()), "ceiling": ceiling, "pfsm_lower": low, "sign_p": sign_p}
            met = rho >= 0.9 and 0.9 <= summary["median_ratio"] <= 1.1 and 0.9 <= summary["ratio_of_sums"] <= 1.1
            lines.append(f"Spearman {rho:.3f} over {len(rows)} FSMs; ratio median {summary['median_ratio']:.3f}, of "
                         f"the sums {summary['ratio_of_sums']:.3f}, range {ratios.min():.3f}..{ratios.max():.3f}; "
                         f"target (Spearman >= 0.9, ratios 0.9-1.1) {'met' if met else 'MISSED'}")
            lines.append(f"noise ceiling: two independent 30-seed measurements of these FSMs (ARGoS's per-seed scores "
                         f"resampled twice) rank-correlate {ceiling[1]:.3f} (median; 90 % of resamples "
                         f"{ceiling[0]:.3f}..{ceiling[2]:.3f}); pfsm below ARGoS on {low} of {len(rows)} FSMs "
                         f"(sign test p = {sign_p:.2g})")
            summary["met"] = met
            table[mission] = summary
        lines.append("")
    return "\n".join(lines) + "\n", table


def figure(reference: Path, runs: int, done: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(COMPARED), figsize=(4.2 * len(COMPARED), 4.0))
    for ax, mission in zip(axes, COMPARED, strict=True):
        rows = read_reference(reference / f"chocolate_{mission}.tsv")
        ar = [np.asarray(r["argos"]) for r in rows]
        pf = [np.asarray(done[(mission, r["id"], runs)]["pfsm"]) for r in rows]
        x = [a.mean() for a in ar]
        y = [p.mean() for p in pf]
        ax.errorbar(x, y, xerr=[1.96 * a.std(ddof=1) / math.sqrt(len(a)) for a in ar],
                    yerr=[1.96 * p.std(ddof=1) / math.sqrt(len(p)) for p in pf], fmt="o", ms=4, capsize=2)
        low, high = min(x + y), max(x + y)
        ax.plot([low, high], [low, high], "k--", lw=0.8)
        ax.set_title(f"{mission.upper()}" + (" (minimised)" if mission == "spc" else ""))
        ax.set_xlabel("ARGoS3 + AutoMoDe mean (30 seeds)")
        ax.set_ylabel(f"pfsm mean ({runs} seeds)")
    fig.suptitle("Mean score of each reference FSM, 95 % intervals; dashed: equal")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reference", type=Path, default=DEFAULT_REFERENCE)
    ap.add_argument("--runs", type=int, default=30)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    store = RESULTS / "chocolate_agreement.jsonl"
    done = simulate_missing(args.reference, args.runs, args.workers, store)
    text, _ = report(args.reference, args.runs, done)
    (RESULTS / "chocolate_agreement.txt").write_text(text)
    figure(args.reference, args.runs, done, ROOT / "docs" / "img" / "chocolate_agreement.png")
    print(text)


if __name__ == "__main__":
    main()
