"""Does the noise-ceiling model fit the thesis experiments' runs? A split-half check (issue 10).

`estimators.noise_ceiling_spearman` guesses each base's true target means by shrinking the measured
ones (`denoised_means`) and assumes normal noise with the targets' standard errors. Its claims can
be checked on the stored runs without knowing the truth: split each target's 30 runs into two
halves of 15 (the same seeds for every target of a base, as the experiments measure on common
seeds) and rank the targets of a base by one half against the other. The model predicts that
split-half Spearman too: two independent measurements around the true means, each with sqrt(2)
times the 30-run standard error. Where the model's prediction and the observed value agree, its
ceilings are trustworthy; where the observed value is higher, the model's shrinkage is too strong.

    .venv/bin/python benchmarks/analyses/noise_ceiling_check.py   # reads benchmarks/runs/thesis/full; no simulation

Writes benchmarks/results/noise_ceiling_check.txt.
"""

from __future__ import annotations

import datetime
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]  # the repository: this file is benchmarks/analyses/
sys.path.insert(0, str(ROOT))

from estimators import denoised_means  # noqa: E402
from estimators.metrics import spearman_rows  # noqa: E402
from optimizer.run_store import RunStore  # noqa: E402
from sim import derive_seeds  # noqa: E402

SPLITS = 200  # random halvings of the seeds per base
DRAWS = 2000  # the model's simulated pairs of half-measurements per base


def split_half(scores: np.ndarray, rng: np.random.Generator) -> tuple[float, float]:
    """(observed, model-predicted) split-half within-base Spearman for one base: `scores` targets x runs."""
    n_runs = scores.shape[1]
    halves = np.array([rng.permutation(n_runs) for _ in range(SPLITS)])
    first = np.stack([scores[:, h[: n_runs // 2]].mean(axis=1) for h in halves])
    second = np.stack([scores[:, h[n_runs // 2:]].mean(axis=1) for h in halves])
    rho = spearman_rows(first, second)  # nan where a half ties every target (all scoring 0, say)
    observed = float(np.mean(rho[~np.isnan(rho)])) if not np.isnan(rho).all() else np.nan
    se = scores.std(axis=1, ddof=1) / np.sqrt(n_runs)
    true = denoised_means(scores.mean(axis=1), se)
    if np.ptp(true) == 0:
        return observed, 0.0
    half_se = se * np.sqrt(2)
    a = true + half_se * rng.standard_normal((DRAWS, true.size))
    b = true + half_se * rng.standard_normal((DRAWS, true.size))
    return observed, float(np.nanmean(spearman_rows(a, b)))


def check(runs_dir: Path, results_dir: Path) -> list[str]:
    lines = []
    for experiment in ("prediction", "local-search"):
        for mission in ("foraging", "aggregation", "shelter"):
            plan_path = results_dir / f"{experiment}-{mission}" / "plan.json"
            if not plan_path.exists() or not (runs_dir / mission).exists():
                lines.append(f"{experiment:12s} {mission:11s} (no plan or no runs)")
                continue
            plan = json.loads(plan_path.read_text())
            scale = plan["config"]["scale"]
            store = RunStore(runs_dir / mission, mission, scale["steps"], scale["robots"])
            seeds = derive_seeds(plan["config"]["seed"], scale["runs"])
            rng = np.random.default_rng(0)
            per_kind: dict[str, list[tuple[float, float]]] = {}
            for base in plan["bases"]:
                for kind in dict.fromkeys(t["kind"] for t in base["targets"]):
                    texts = [t["fsm"] for t in base["targets"] if t["kind"] == kind]
                    if len(texts) < 2:
                        continue
                    scores = np.array([[store.score(t, s) for s in seeds] for t in texts], dtype=np.float64)
                    if np.isnan(scores).any() or np.ptp(scores.mean(axis=1)) == 0:
                        continue
                    per_kind.setdefault(kind, []).append(split_half(scores, rng))
            store.close()
            for kind, pairs in per_kind.items():
                observed, model = np.array(pairs).T
                lines.append(f"{experiment:12s} {mission:11s} {kind:13s} bases {len(pairs):2d}: observed "
                             f"{np.nanmean(observed):+.2f}, model {np.mean(model):+.2f}")
    return lines


def main() -> None:
    runs_dir, results_dir = ROOT / "benchmarks/runs/thesis/full", ROOT / "docs/results"
    lines = [f"# benchmarks/analyses/noise_ceiling_check.py, {datetime.date.today().isoformat()}: "
             "split-half within-base "
             f"Spearman (15 runs against the other 15, {SPLITS} random halvings per base, averaged over bases) "
             "observed on the thesis experiments' stored runs, and as the noise-ceiling model predicts it "
             f"({DRAWS} simulated pairs of half-measurements around each base's denoised means)", ""]
    lines += check(runs_dir, results_dir)
    out = ROOT / "benchmarks/results/noise_ceiling_check.txt"
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
