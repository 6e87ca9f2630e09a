"""The irace arm of the search benchmark: irace 3.5 over the AutoMoDe-Chocolate grammar, pfsm's simulator as target.

    .venv/bin/python benchmarks/irace/run_irace.py --mission foraging --budget 2000 --seed 1 --out DIR

runs one irace (maxExperiments = budget, irace's defaults otherwise, real parameters with 2
digits as AutoMoDe) in DIR and writes DIR/result.json: the final elites, and the trajectory of
irace's iteration elites against the runs spent. Resumable: every completed simulation is
cached in DIR/cache.jsonl; rerunning a killed DIR restarts irace with the same seed, which
replays the same runs, answered from the cache. A DIR with a result.json is left as it is.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks.irace.params import parameters_text  # noqa: E402
from benchmarks.irace.worker import SOCKET_ENV, Cache, Setup, Worker  # noqa: E402
from sim import emit_fsm, parse_fsm  # noqa: E402

HERE = Path(__file__).resolve().parent
DIGITS = 2  # AutoMoDe's irace setting; irace's own default is 4


def canonical(text: str) -> str:
    return emit_fsm(parse_fsm(text, strict=True), with_id=False)


# irace calls this once per batch of runs (all the configurations to run on one instance): one
# target-runner process for the batch instead of one per run, the worker runs them 2 at a time.
_BATCH_RUNNER = """targetRunnerParallel = function(experiments, exec.target.runner, scenario, target.runner) {
  calls <- vapply(experiments, function(e) paste(e$id.configuration, e$id.instance, e$seed, e$instance,
                  irace::buildCommandLine(e$configuration, e$switches)), "")
  args <- c("-S", "-E", shQuote(scenario$targetRunner), "--batch")  # system2 quotes the command itself
  out <- suppressWarnings(system2(scenario$targetRunnerLauncher, args, input = calls, stdout = TRUE))
  costs <- suppressWarnings(as.numeric(out))
  if (!is.null(attr(out, "status")) || length(costs) != length(calls) || anyNA(costs)) {
    stop("the target runner failed")
  }
  lapply(costs, function(cost) list(cost = cost, time = NA))
}
"""


def _scenario(out: Path, budget: int, seed: int, options: dict[str, Any]) -> str:
    settings: dict[str, Any] = {
        "parameterFile": "parameters.txt",
        "trainInstancesDir": "",
        "trainInstancesFile": "instances.txt",
        "execDir": str(out),
        "logFile": str(out / "irace.Rdata"),
        "targetRunner": str(HERE / "target_runner.py"),
        "targetRunnerLauncher": sys.executable,
        "targetRunnerLauncherArgs": "-S -E {targetRunner} {targetRunnerArgs}",  # no site: fast start
        "maxExperiments": budget,
        "seed": seed,
        "digits": DIGITS,
        **options,
    }
    return "".join(f"{k} = {json.dumps(v)}\n" for k, v in settings.items()) + _BATCH_RUNNER


def _socket_path(out: Path) -> tuple[Path, Path | None]:
    """This attempt's worker socket: in DIR unless too long for AF_UNIX (then in a temporary folder).

    One name per attempt, so that the irace of a killed attempt, if still running, cannot reach
    this attempt's worker: its next call fails and it stops.
    """
    for stale in out.glob("worker-*.sock"):
        stale.unlink()
    path = out / f"worker-{os.getpid()}.sock"
    if len(str(path)) < 100:
        return path, None
    tmp = Path(tempfile.mkdtemp(prefix="pfsm-irace-"))
    return tmp / path.name, tmp


def read_log(out: Path) -> dict[str, Any]:
    """Iteration elites, final elites and experiments used, from irace's log file (via R)."""
    lines = subprocess.run(["Rscript", str(HERE / "read_log.R"), str(out / "irace.Rdata")], check=True,
                           capture_output=True, text=True).stdout.splitlines()
    rows = [line.split("\t") for line in lines]
    trajectory = [{"iteration": int(r[1]), "runs": int(r[2]), "irace_id": int(r[3]), "elite": canonical(r[5]),
                   "irace_mean": -float(r[4])} for r in rows if r[0] == "iteration"]
    finals = [{"irace_id": int(r[1]), "elite": canonical(r[3]), "irace_mean": -float(r[2])}
              for r in rows if r[0] == "final"]
    used = next(int(r[1]) for r in rows if r[0] == "used")
    return {"runs_used": used, "final_elites": finals, "trajectory": trajectory}


def run_irace(mission: str, budget: int, seed: int, out: Path, *, steps: int = 2500, robots: int = 20,
              workers: int = 2, irace_options: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run (or finish, or just read) the irace of DIR `out`; returns the content of result.json.

    `irace_options`: more irace scenario settings (name: value), e.g. {"nbIterations": 2} for tests.
    """
    out = out.resolve()  # irace reads the scenario's paths relative to the scenario file
    out.mkdir(parents=True, exist_ok=True)
    result_file = out / "result.json"
    if result_file.exists():
        return json.loads(result_file.read_text())
    if shutil.which("Rscript") is None:
        raise SystemExit("Rscript not found: install R and irace 3.5 (Debian: apt-get install r-cran-irace)")
    options = irace_options or {}
    identity = {"mission": mission, "budget": budget, "seed": seed, "steps": steps, "robots": robots,
                **({"irace_options": options} if options else {})}
    run_file = out / "run.json"
    if run_file.exists() and json.loads(run_file.read_text()) != identity:
        raise SystemExit(f"{out} holds another run: {run_file.read_text()}")
    run_file.write_text(json.dumps(identity) + "\n")
    (out / "parameters.txt").write_text(parameters_text())
    (out / "instances.txt").write_text(f"{mission}\n")  # one instance; irace's seeds are the simulator seeds
    (out / "scenario.txt").write_text(_scenario(out, budget, seed, options))
    (out / "irace.Rdata").unlink(missing_ok=True)

    socket_path, tmp = _socket_path(out)
    worker = Worker(socket_path, Cache(out / "cache.jsonl"), Setup(mission, steps, robots), workers)
    start = time.perf_counter()
    try:
        with (out / "irace.log").open("a") as log:
            log.write(f"### irace started {time.strftime('%Y-%m-%d %H:%M:%S')}, {len(worker.cache)} cached runs\n")
            log.flush()
            rc = subprocess.run(["Rscript", "-e", 'irace::irace.cmdline(c("--scenario", "scenario.txt"))'],
                                cwd=out, env={**os.environ, SOCKET_ENV: str(socket_path)},
                                stdout=log, stderr=subprocess.STDOUT).returncode
        wall = time.perf_counter() - start
    finally:
        worker.close()
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    if rc != 0:
        raise SystemExit(f"irace failed (exit status {rc}); see {out / 'irace.log'}")
    attempts = (out / "irace.log").read_text().count("### irace started")
    result = {**identity, "workers": workers, **read_log(out), "wall_s": round(wall, 1), "attempts": attempts,
              "sim_runs_computed": worker.computed, "sim_runs_from_cache": worker.cached}
    tmp_file = result_file.with_suffix(".tmp")
    tmp_file.write_text(json.dumps(result, indent=1) + "\n")
    tmp_file.replace(result_file)
    return result


def trajectory(out_dir: str | Path) -> list[tuple[int, str]]:
    """(runs spent, best-so-far elite FSM) after each irace iteration of a finished DIR."""
    result = json.loads((Path(out_dir) / "result.json").read_text())
    return [(row["runs"], row["elite"]) for row in result["trajectory"]]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mission", required=True)
    parser.add_argument("--budget", type=int, required=True, help="irace's maxExperiments (simulation runs)")
    parser.add_argument("--seed", type=int, required=True, help="irace's seed")
    parser.add_argument("--out", type=Path, required=True, help="run directory")
    parser.add_argument("--steps", type=int, default=2500)
    parser.add_argument("--robots", type=int, default=20)
    parser.add_argument("--workers", type=int, default=2, help="simulations at once (worker processes)")
    args = parser.parse_args(argv)
    result = run_irace(args.mission, args.budget, args.seed, args.out, steps=args.steps, robots=args.robots,
                       workers=args.workers)
    best = result["final_elites"][0]
    print(f"irace used {result['runs_used']} runs in {result['wall_s']} s; final elite (irace mean "
          f"{best['irace_mean']:g}): {best['elite']}")


if __name__ == "__main__":
    main()
