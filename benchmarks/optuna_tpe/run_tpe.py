"""The Optuna arm of the search benchmark: TPE over the AutoMoDe-Chocolate grammar, pfsm's simulator as objective.

The search space is define-by-run and generated from `sim.fsm` through the irace parameter file's
own description (`benchmarks/irace/params.py`), so the two peers search the same grammar: a
parameter is asked for only when its condition holds (a state's behaviour parameter only for that
behaviour, a transition's fields only below the state's transition count, xi and eta only for the
neighbour conditions), reals on irace's 2-digit grid. A transition target's domain depends on the
number of states, so it is asked under a name that carries that number (`N0x1|3`): every name keeps
one distribution. The sampler is `TPESampler(seed, multivariate=True, group=True)`, Optuna's
setting for conditional spaces; each trial is one FSM measured on the same SEEDS_PER_TRIAL seeds
(common random numbers, as every FSM of a pfsm search), so a budget of B runs buys B // 5 trials.
The best-so-far is the trial with the highest mean.

Nothing is lost: every run's score goes to cache.jsonl as it completes. A killed run starts the
study again from trial 0 with the same seed; TPE then asks for the same FSMs (it is deterministic
given the scores), the cache answers them, and it goes on where it stopped.

    .venv/bin/python benchmarks/optuna_tpe/run_tpe.py --mission aac --budget 2000 --seed 1 --out DIR
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from concurrent.futures import Executor
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from benchmarks.irace.params import Param, command_line, draw_config  # noqa: E402
from benchmarks.irace.worker import Cache  # noqa: E402
from sim import SimJob, emit_fsm, parse_fsm  # noqa: E402
from sim.fsm import IRACE_MAX_STATES  # noqa: E402
from sim.runner import derive_seeds, score_job  # noqa: E402

SEEDS_PER_TRIAL = 5
SEED_MASTER = 1_000_003  # the trials' common seeds: derive_seeds(SEED_MASTER + seed, 5), apart from the test seeds


def suggest_fsm(trial: Any, max_states: int = IRACE_MAX_STATES) -> str:
    """One FSM of the grammar, asked of an Optuna trial parameter by parameter (define-by-run)."""
    def draw(p: Param, hi: int | float) -> int | float:
        if p.kind == "c":
            return int(trial.suggest_categorical(p.name, list(p.domain)))
        if p.upper_minus is not None:  # a target: 0 .. NumStates - 2, one name per number of states
            return trial.suggest_int(f"{p.name}|{int(hi) + p.upper_minus}", int(p.domain[0]), int(hi))
        if p.kind == "i":
            return trial.suggest_int(p.name, int(p.domain[0]), int(hi))
        return round(trial.suggest_float(p.name, float(p.domain[0]), float(hi), step=0.01), 2)

    config = draw_config(draw, max_states)
    return emit_fsm(parse_fsm(command_line(config, max_states), strict=True), with_id=False)


def trial_seeds(seed: int) -> list[int]:
    return derive_seeds(SEED_MASTER + seed, SEEDS_PER_TRIAL)


def run_tpe(mission: str, budget: int, seed: int, out: Path, *, steps: int = 2500, robots: int = 20,
            executor: Executor | None = None) -> dict[str, Any]:
    """Run (or finish, or just read) the TPE study of DIR `out`; returns the content of result.json."""
    import optuna

    out.mkdir(parents=True, exist_ok=True)
    result_file = out / "result.json"
    if result_file.exists():
        return json.loads(result_file.read_text())
    identity = {"mission": mission, "budget": budget, "seed": seed, "steps": steps, "robots": robots,
                "seeds_per_trial": SEEDS_PER_TRIAL, "optuna": optuna.__version__}
    run_file = out / "run.json"
    if run_file.exists() and json.loads(run_file.read_text()) != identity:
        raise SystemExit(f"{out} holds another run: {run_file.read_text()}")
    run_file.write_text(json.dumps(identity) + "\n")
    cache, seeds = Cache(out / "cache.jsonl"), trial_seeds(seed)
    trajectory: list[dict[str, Any]] = []
    best = {"mean": -float("inf")}
    start = time.perf_counter()

    def objective(trial: Any) -> float:
        fsm = suggest_fsm(trial)
        keys = [(fsm, s, mission, steps, robots) for s in seeds]
        jobs = [SimJob(fsm, mission, s, steps, robots) for k, s in zip(keys, seeds, strict=True)
                if cache.get(k) is None]
        scores = map(score_job, jobs) if executor is None else executor.map(score_job, jobs)
        for job, score in zip(jobs, scores, strict=True):
            cache.put((fsm, job.seed, mission, steps, robots), float(score))
        mean = sum(cache[k] for k in keys) / len(keys)
        if mean > best["mean"]:
            best.update(mean=mean, fsm=fsm)
            trajectory.append({"runs": (trial.number + 1) * SEEDS_PER_TRIAL, "best": fsm, "mean": mean})
        return mean

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)  # `group` is experimental
    sampler = optuna.samplers.TPESampler(seed=seed, multivariate=True, group=True)
    study = optuna.create_study(direction="maximize", sampler=sampler)
    try:
        study.optimize(objective, n_trials=budget // SEEDS_PER_TRIAL)
    finally:
        cache.close()
    result = {**identity, "runs_used": len(study.trials) * SEEDS_PER_TRIAL, "trajectory": trajectory,
              "best": best["fsm"], "best_mean": best["mean"], "wall_s": round(time.perf_counter() - start, 1)}
    tmp = result_file.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=1) + "\n")
    tmp.replace(result_file)
    return result


def trajectory(out_dir: str | Path) -> list[tuple[int, str]]:
    """(runs spent, best-so-far FSM) after each trial that improved the best, of a finished DIR."""
    result = json.loads((Path(out_dir) / "result.json").read_text())
    return [(row["runs"], row["best"]) for row in result["trajectory"]]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mission", required=True)
    parser.add_argument("--budget", type=int, required=True, help="simulation runs (trials x 5)")
    parser.add_argument("--seed", type=int, required=True, help="the sampler's seed")
    parser.add_argument("--out", type=Path, required=True, help="run directory")
    parser.add_argument("--steps", type=int, default=2500)
    parser.add_argument("--robots", type=int, default=20)
    args = parser.parse_args(argv)
    result = run_tpe(args.mission, args.budget, args.seed, args.out, steps=args.steps, robots=args.robots)
    print(f"TPE used {result['runs_used']} runs in {result['wall_s']} s; best (mean {result['best_mean']:g} on "
          f"its {SEEDS_PER_TRIAL} seeds): {result['best']}")


if __name__ == "__main__":
    main()
