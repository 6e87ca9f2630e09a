"""`pfsm simulate`: run an FSM in a mission several times; a table of scores (or JSON), optionally the traces."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from optimizer.cli._common import console, err_console, print_json, read_fsm_file
from optimizer.cli._viz import (
    SIMULATE_APPLICATION_ID,
    ConnectOption,
    RrdOption,
    SpawnOption,
    check_sink_options,
    cli_recording,
    wants_recording,
)
from sim.errors import FSMError, MissionError, PfsmError
from sim.fsm import emit_fsm, parse_fsm


def _read_fsm(text: str | None, file: Path | None) -> str:
    if (text is None) == (file is None):
        raise FSMError("give exactly one of --fsm TEXT or --fsm-file FILE")
    if file is not None:
        fsms = read_fsm_file(file)
        if len(fsms) != 1:
            raise FSMError(f"{file}: holds {len(fsms)} FSMs; give a file with exactly one")
        return emit_fsm(fsms[0][1])
    return text  # type: ignore[return-value]


def simulate(
    mission: Annotated[str, typer.Option("--mission", "-m", help="aggregation, foraging or shelter.")],
    fsm: Annotated[str | None, typer.Option("--fsm", help="An AutoMoDe FSM string (quote it).")] = None,
    fsm_file: Annotated[Path | None, typer.Option("--fsm-file", help="A file holding one FSM string.")] = None,
    runs: Annotated[int, typer.Option("--runs", "-n", help="Number of runs.")] = 10,
    seed: Annotated[int, typer.Option("--seed", help="Master seed; per-run seeds are spawned from it.")] = 0,
    workers: Annotated[int, typer.Option("--workers", "-j", help="Worker processes.")] = 1,
    steps: Annotated[int, typer.Option("--steps", help="Control steps per run (0.1 s each).")] = 2500,
    robots: Annotated[int, typer.Option("--robots", help="Robots per run.")] = 20,
    out: Annotated[Path | None, typer.Option("--out", help="Write the traces to this .npz file.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")] = False,
    rrd: RrdOption = None,
    spawn: SpawnOption = False,
    connect: ConnectOption = None,
    record_runs: Annotated[int, typer.Option(
        "--record-runs", help="How many runs (the first ones) --rrd/--spawn/--connect record; each is simulated "
        "once more, with poses.", rich_help_panel="Recording")] = 1,
) -> None:
    """Simulate an FSM: per-run scores, their mean and standard deviation; optionally save the traces."""
    from sim.missions import get_mission
    from sim.runner import derive_seeds, run_many

    text = _read_fsm(fsm, fsm_file)
    parsed = parse_fsm(text)
    name = get_mission(mission).name
    for option, value, low in (("--runs", runs, 1), ("--workers", workers, 1), ("--steps", steps, 1),
                               ("--robots", robots, 1)):
        if value < low:
            raise MissionError(f"{option} is {value}, must be at least {low}")
    recording = wants_recording(rrd, spawn, connect)
    if recording:  # fail on a bad sink before simulating, not after
        check_sink_options(rrd, connect)
        if not 1 <= record_runs <= runs:
            raise MissionError(f"--record-runs is {record_runs}, allowed range 1..{runs} (the number of runs)")
    seeds = derive_seeds(seed, runs)
    with Progress(TextColumn("[progress.description]{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), console=err_console, transient=True) as progress:
        task = progress.add_task(f"simulating {name}", total=runs)
        traces = run_many(parsed, name, seeds, steps=steps, robots=robots, workers=workers,
                          progress=lambda done: progress.update(task, completed=done))
    scores = traces.scores
    if recording:  # rerun is imported only here
        from viz import record_simulations

        with cli_recording(rrd, spawn, connect, f"pfsm simulate {name} seed {seed}",
                           SIMULATE_APPLICATION_ID) as rec:
            record_simulations(rec, parsed, name, seeds[:record_runs], steps=steps, robots=robots,
                               scores=[float(s) for s in scores[:record_runs]])
    mean = float(np.mean(scores))
    std = float(np.std(scores, ddof=1)) if runs > 1 else 0.0
    if out is not None:
        try:
            traces.save(out)
        except OSError as exc:
            raise PfsmError(f"{out}: cannot write ({exc.strerror})") from None
    if as_json:
        print_json({"fsm": emit_fsm(parsed), "mission": name, "steps": steps, "robots": robots,
                    "master_seed": seed, "seeds": [int(s) for s in seeds], "scores": [float(s) for s in scores],
                    "mean": mean, "std": std, "out": None if out is None else str(out)})
        return
    console.print(f"{name}: {runs} run(s) of {steps} steps, {robots} robots", highlight=False)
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


def register(app: typer.Typer) -> None:
    app.command("simulate")(simulate)
