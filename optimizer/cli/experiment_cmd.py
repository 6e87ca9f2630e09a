"""`pfsm experiment prediction|local-search`: the thesis's protocols for judging estimators."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from optimizer.cli._common import (
    MISSION_HELP,
    STEPS_HELP,
    console,
    err_console,
    make_executor,
    print_json,
    read_fsm_file,
)
from optimizer.executors import default_workers
from optimizer.experiments import TARGET_KINDS, PredictionResult, prediction_experiment
from sim.errors import PfsmError
from sim.fsm import FSM, parse_fsm


def read_base(base: str | None, base_file: Path | None, line: int) -> FSM:
    """The base FSM from the option text or from line `line` (1-based) of a file."""
    if (base is None) == (base_file is None):
        raise PfsmError("give exactly one of --base or --base-file")
    if base_file is not None:
        fsms = read_fsm_file(base_file)
        if not 1 <= line <= len(fsms):
            raise PfsmError(f"--line {line}: {base_file} has {len(fsms)} FSM(s)")
        return fsms[line - 1][1]
    return parse_fsm(base)


def _show(result: PredictionResult) -> None:
    from sim.missions import get_mission

    units = " (pfsm's objective, -score: higher is better; p_k needs a positive base)" \
        if get_mission(result.mission).minimise else ""
    console.print(f"[bold]{result.mission}[/], {len(result.targets)} targets of kind {result.kind}; base measured "
                  f"{result.base_mean:.4g}; targets measured {min(result.measured):.4g}..{max(result.measured):.4g}"
                  f"{units}", highlight=False)
    table = Table(title_justify="left", caption="r: Pearson, rho: Spearman, top3: the best target is in the top 3 "
                  "by prediction; p_k lower is better; ms per target; mean ESS of the weights", caption_justify="left")
    for column in ("estimator", "NSE", "r", "rho", "top3", "p_1", "p_2", "p_3", "p_4", "ms", "ESS"):
        table.add_column(column, justify="right" if column != "estimator" else "left", no_wrap=True)
    for s in result.scores:
        pk = [f"{v:.2f}" for v in s.p_k] + [""] * (4 - len(s.p_k))
        table.add_row(s.estimator, f"{s.nse:.3g}", f"{s.pearson:.2f}", f"{s.spearman:.2f}",
                      "yes" if s.top3_hit else "no", *pk, f"{1000 * s.seconds_per_target:.0f}",
                      "" if s.mean_ess is None else f"{s.mean_ess:.0f}")
    for name, values in (("(random)", result.p_k_random), ("(perfect)", result.p_k_perfect)):
        if values:
            table.add_row(name, "", "", "", "", *([f"{v:.2f}" for v in values] + [""] * (4 - len(values))), "", "")
    console.print(table)


def _run(kind: str, mission: str, base: str | None, base_file: Path | None, line: int, count: int,
         estimator: list[str], runs: int, seed: int, steps: int | None, robots: int, workers: int,
         scheduler: str | None, as_json: bool) -> None:
    fsm = read_base(base, base_file, line)
    count = fsm.n_states if kind == "removal" else count
    err_console.print(f"simulating the base and up to {count} targets x {runs} runs...")
    with make_executor(workers, scheduler) as executor:
        result = prediction_experiment(fsm, mission, kind=kind, count=count, estimators=estimator, runs=runs,
                                       seed=seed, steps=steps, robots=robots, executor=executor)
    if as_json:
        print_json(dataclasses.asdict(result))
    else:
        _show(result)


_Base = Annotated[str | None, typer.Option(help="Base FSM (AutoMoDe string).")]
_BaseFile = Annotated[Path | None, typer.Option(help="File of FSMs, one per line (see --line).")]
_Line = Annotated[int, typer.Option(help="Which line of --base-file (1-based).")]
_Est = Annotated[list[str], typer.Option("--estimator", "-e", help="Estimator(s) to judge; repeat the option.")]
_Mission = Annotated[str, typer.Option("--mission", "-m", help=MISSION_HELP)]
_Runs = Annotated[int, typer.Option("--runs", "-n", help="Runs per FSM (same seeds for all).")]
_Seed = Annotated[int, typer.Option("--seed", "-s", help="Master seed.")]
_Steps = Annotated[int | None, typer.Option(help=STEPS_HELP, show_default=False)]
_Robots = Annotated[int, typer.Option(help="Robots per run.")]
_CORES = default_workers()
_Workers = Annotated[int, typer.Option("--workers", "-j", help="Local worker processes (default: this machine's "
                                       "cores).", show_default=False)]
_Scheduler = Annotated[str | None, typer.Option(help="Dask scheduler address.")]
_Json = Annotated[bool, typer.Option("--json", help="Print JSON.")]


def prediction(
    mission: _Mission = "foraging", base: _Base = None, base_file: _BaseFile = None, line: _Line = 1,
    kind: Annotated[str, typer.Option(help=f"Targets: {', '.join(TARGET_KINDS)}.")] = "params-mild",
    targets: Annotated[int, typer.Option(help="Number of targets (removal: every state).")] = 20,
    estimator: _Est = ["dwis"],  # noqa: B006 (typer needs a list default)
    runs: _Runs = 30, seed: _Seed = 0, steps: _Steps = None, robots: _Robots = 20, workers: _Workers = _CORES,
    scheduler: _Scheduler = None, as_json: _Json = False,
) -> None:
    """Prediction quality: NSE, Pearson, Spearman of each estimator on targets of one kind."""
    if kind not in TARGET_KINDS:
        raise PfsmError(f"--kind {kind!r}: known kinds are {', '.join(TARGET_KINDS)}")
    _run(kind, mission, base, base_file, line, targets, estimator, runs, seed, steps, robots, workers, scheduler,
         as_json)


def local_search(
    mission: _Mission = "foraging", base: _Base = None, base_file: _BaseFile = None, line: _Line = 1,
    neighbours: Annotated[int, typer.Option(help="Neighbourhood size.")] = 30,
    estimator: _Est = ["dwis"],  # noqa: B006
    runs: _Runs = 30, seed: _Seed = 0, steps: _Steps = None, robots: _Robots = 20, workers: _Workers = _CORES,
    scheduler: _Scheduler = None, as_json: _Json = False,
) -> None:
    """The thesis's local-search protocol: p_k(N) of each estimator's ranking of a measured neighbourhood."""
    _run("neighbourhood", mission, base, base_file, line, neighbours, estimator, runs, seed, steps, robots, workers,
         scheduler, as_json)


def register(app: typer.Typer) -> None:
    group = typer.Typer(help="The thesis's experiment protocols for judging estimators.", no_args_is_help=True)
    group.command("prediction")(prediction)
    group.command("local-search")(local_search)
    app.add_typer(group, name="experiment")
