"""`pfsm simulate`: run an FSM in a mission several times; a table of scores (or JSON), optionally the traces."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table
from scipy import stats

from optimizer.cli._common import (
    MISSION_HELP,
    STEPS_HELP,
    console,
    err_console,
    make_executor,
    print_json,
    read_fsm_lines,
)
from optimizer.cli._viz import (
    SIMULATE_APPLICATION_ID,
    ConnectOption,
    RrdOption,
    SpawnOption,
    check_sink_options,
    cli_recording,
    wants_recording,
)
from optimizer.executors import default_workers
from sim.errors import FSMError, MissionError, PfsmError
from sim.fsm import emit_fsm, parse_fsm


def _ci95(scores: np.ndarray) -> list[float] | None:
    """Student-t 95% interval of the mean over the runs (None for a single run)."""
    n = len(scores)
    if n < 2:
        return None
    half = float(stats.t.ppf(0.975, n - 1) * np.std(scores, ddof=1) / math.sqrt(n))
    return [float(np.mean(scores)) - half, float(np.mean(scores)) + half]


def _progress() -> Progress:
    return Progress(TextColumn("[progress.description]{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TimeElapsedColumn(), console=err_console, transient=True)


def simulate(
    mission: Annotated[str, typer.Option("--mission", "-m", help=MISSION_HELP)],
    fsm: Annotated[str | None, typer.Option("--fsm", help="An AutoMoDe FSM string (quote it).")] = None,
    fsm_file: Annotated[Path | None, typer.Option(
        "--fsm-file", "-f", help="A file of FSMs, one per line (`--fsm-config ID` prefixes, blank lines and # comments "
        "allowed): each is simulated on the same seeds, one row per FSM.")] = None,
    runs: Annotated[int, typer.Option("--runs", "-n", help="Number of runs.")] = 10,
    seed: Annotated[int, typer.Option("--seed", "-s", help="Master seed; per-run seeds are spawned from it.")] = 0,
    workers: Annotated[int, typer.Option("--workers", "-j", help="Worker processes (default: this machine's cores).",
                                         show_default=False)] = default_workers(),
    scheduler: Annotated[str | None, typer.Option(help="Dask scheduler address, e.g. tcp://host:8786.")] = None,
    steps: Annotated[int | None, typer.Option("--steps", help=STEPS_HELP, show_default=False)] = None,
    robots: Annotated[int, typer.Option("--robots", help="Robots per run.")] = 20,
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Write the traces to this .npz file.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")] = False,
    rrd: RrdOption = None,
    spawn: SpawnOption = False,
    connect: ConnectOption = None,
    record_runs: Annotated[int, typer.Option(
        "--record-runs", help="How many runs (the first ones) --rrd/--spawn/--connect record; each is simulated "
        "once more, with poses.", rich_help_panel="Recording")] = 1,
) -> None:
    """Simulate an FSM (per-run scores, mean, std; optionally its traces) or a file of FSMs (a row each).

    Scores are printed as ARGoS prints them (SPC's is minimised); the traces of --out hold pfsm's
    maximised objective."""
    from sim.missions import get_mission, mission_key
    from sim.runner import derive_seeds, run_many

    if (fsm is None) == (fsm_file is None):
        raise FSMError("give exactly one of --fsm TEXT or --fsm-file FILE")
    the_mission = get_mission(mission)
    name = mission_key(mission)
    steps = the_mission.default_steps if steps is None else steps
    for option, value, low in (("--runs", runs, 1), ("--workers", workers, 1), ("--steps", steps, 1),
                               ("--robots", robots, 1)):
        if value < low:
            raise MissionError(f"{option} is {value}, must be at least {low}")
    recording = wants_recording(rrd, spawn, connect)
    if fsm_file is not None:
        if out is not None or recording:
            raise PfsmError("--out, --rrd, --spawn and --connect take one FSM: use --fsm")
        _simulate_file(fsm_file, name, runs, seed, workers, scheduler, steps, robots, as_json, the_mission.score)
        return
    parsed = parse_fsm(fsm)
    if recording:  # fail on a bad sink before simulating, not after
        check_sink_options(rrd, connect)
        if not 1 <= record_runs <= runs:
            raise MissionError(f"--record-runs is {record_runs}, allowed range 1..{runs} (the number of runs)")
    seeds = derive_seeds(seed, runs)
    with make_executor(workers, scheduler) as executor, _progress() as progress:
        task = progress.add_task(f"simulating {name}", total=runs)
        traces = run_many(parsed, name, seeds, steps=steps, robots=robots, executor=executor,
                          progress=lambda done: progress.update(task, completed=done))
    scores = np.array([the_mission.score(s) for s in traces.scores])
    if recording:  # rerun is imported only here
        from viz import record_simulations

        with cli_recording(rrd, spawn, connect, f"pfsm simulate {name} seed {seed}",
                           SIMULATE_APPLICATION_ID) as rec:
            record_simulations(rec, parsed, name, seeds[:record_runs], steps=steps, robots=robots,
                               scores=[float(s) for s in traces.scores[:record_runs]])
    mean = float(np.mean(scores))
    std = float(np.std(scores, ddof=1)) if runs > 1 else 0.0
    if out is not None:
        try:
            traces.save(out)
        except OSError as exc:
            raise PfsmError(f"{out}: cannot write ({exc.strerror})") from None
    if as_json:
        from sim.argos import automode_command

        print_json({"fsm": emit_fsm(parsed), "argos_command": automode_command(parsed, name),
                    "mission": name, "minimised": the_mission.minimise, "steps": steps, "robots": robots,
                    "master_seed": seed, "seeds": [int(s) for s in seeds], "scores": [float(s) for s in scores],
                    "mean": mean, "std": std, "ci95": _ci95(scores), "out": None if out is None else str(out)})
        return
    sense = " (scores as ARGoS prints them: lower is better)" if the_mission.minimise else ""
    console.print(f"{name}: {runs} run(s) of {steps} steps, {robots} robots{sense}", highlight=False)
    table = Table()
    for column in ("run", "seed", "score"):
        table.add_column(column, justify="right")
    for k, (s, score) in enumerate(zip(seeds, scores, strict=True)):
        table.add_row(str(k), str(s), f"{score:g}")
    table.add_section()
    table.add_row("mean", "", f"{mean:.4g}")
    table.add_row("std", "", f"{std:.4g}" if math.isfinite(std) else "")
    console.print(table)
    if out is not None:
        console.print(f"traces written to {out}", highlight=False)


def _simulate_file(path: Path, mission: str, runs: int, seed: int, workers: int, scheduler: str | None,
                   steps: int, robots: int, as_json: bool, score: Callable[[float], float]) -> None:
    """Every good line of the file on the same seeds, one row each; bad lines reported, then exit code 2."""
    from sim.argos import automode_command
    from sim.runner import derive_seeds, score_many

    fsms, errors = read_fsm_lines(path)
    seeds = derive_seeds(seed, runs)
    rows = []
    if fsms:
        with make_executor(workers, scheduler) as executor, _progress() as progress:
            task = progress.add_task(f"simulating {len(fsms)} FSMs in {mission}", total=len(fsms) * runs)
            scores = score_many([f for _, f in fsms], mission, seeds, steps=steps, robots=robots,
                                executor=executor, progress=lambda done: progress.update(task, completed=done))
        scores = np.vectorize(score, otypes=[np.float64])(scores)
        for (where, parsed), row in zip(fsms, scores, strict=True):
            rows.append({"line": int(where.rsplit(":", 1)[1]), "id": parsed.id, "fsm": emit_fsm(parsed, with_id=False),
                         "argos_command": automode_command(parsed, mission),
                         "scores": [float(x) for x in row], "mean": float(np.mean(row)),
                         "std": float(np.std(row, ddof=1)) if runs > 1 else 0.0, "ci95": _ci95(row)})
    if as_json:
        print_json({"file": str(path), "mission": mission, "steps": steps, "robots": robots, "master_seed": seed,
                    "seeds": [int(s) for s in seeds], "fsms": rows, "errors": errors})
    elif rows:
        console.print(f"{mission}: {len(rows)} FSM(s) x {runs} run(s) of {steps} steps, {robots} robots, "
                      f"master seed {seed} (the same seeds for every FSM)", highlight=False)
        table = Table()
        for column, justify in (("line", "right"), ("id", "left"), ("mean", "right"), ("std", "right"),
                                ("95% CI", "right"), ("scores", "left")):
            table.add_column(column, justify=justify)
        for row in rows:
            ci = row["ci95"]
            table.add_row(str(row["line"]), row["id"] or "", f"{row['mean']:.4g}", f"{row['std']:.4g}",
                          f"{ci[0]:.4g} .. {ci[1]:.4g}" if ci else "",
                          " ".join(f"{x:g}" for x in row["scores"]))
        console.print(table)
    for message in errors:
        err_console.print(f"[bold red]error:[/] {message}", highlight=False, markup=True, soft_wrap=True)
    if errors:
        raise typer.Exit(2)


def register(app: typer.Typer) -> None:
    app.command("simulate")(simulate)
