"""`pfsm export argos`: an ARGoS3 experiment file for AutoMoDe that matches a pfsm mission."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from optimizer.cli._common import MISSION_HELP, err_console
from sim.errors import PfsmError

# sim.argos imports the engine (pymunk, numba): loaded only when the command runs, so the defaults
# that live there are named in the help rather than imported here.


def argos(
    mission: Annotated[str, typer.Option("--mission", "-m", help=MISSION_HELP)],
    output: Annotated[Path | None, typer.Option(
        "--out", "-o", "--output", help="Write the .argos file here (default: stdout).")] = None,
    steps: Annotated[int | None, typer.Option(
        "--steps", help="Run length in control steps, one ARGoS tick each (default: the mission's run length, "
        "sim.engine.DEFAULT_STEPS: 2500 = 250 s for Vanilla's missions and shelter, 1200 = 120 s for aac, cfa, lcn "
        "and spc).", show_default=False)] = None,
    robots: Annotated[int | None, typer.Option(
        "--robots", help="Number of e-pucks, named so that their AutoMoDe ids are 1..N (default: "
        "sim.engine.DEFAULT_ROBOTS: 20).", show_default=False)] = None,
    seed: Annotated[int | None, typer.Option(
        "--seed", "-s", help="ARGoS random_seed (0: ARGoS takes one from the clock); automode_main's own "
        "--seed overrides it (default: 1).", show_default=False)] = None,
    loop_functions_dir: Annotated[str | None, typer.Option(
        "--loop-functions-dir", help="The loop-functions folder of an experiments-loop-functions build; a "
        "relative path is resolved by ARGoS from the directory automode_main runs in (default: "
        "experiments-loop-functions/build/loop-functions).", show_default=False)] = None,
    controller_library: Annotated[str | None, typer.Option(
        "--controller-library", help="Path of ARGoS3-AutoMoDe's libautomode.so (default: "
        "ARGoS3-AutoMoDe/build/src/libautomode.so).", show_default=False)] = None,
    all_walls: Annotated[bool, typer.Option(
        "--all-walls", help="Also write the walls that the mission's loop functions build themselves "
        "(the shelter's three), for loop functions that do not.")] = False,
) -> None:
    """Write an ARGoS3 .argos experiment for AutoMoDe matching a pfsm mission (run it with automode_main)."""
    from sim import argos as A
    from sim.missions import get_mission

    warning = get_mission(mission).argos_warning
    if warning:
        err_console.print(f"[bold yellow]warning:[/] {warning}", highlight=False, soft_wrap=True)
    text = A.argos_experiment(
        mission,
        steps=steps,
        robots=robots,
        seed=A.DEFAULT_SEED if seed is None else seed,
        loop_functions_dir=A.DEFAULT_LOOP_FUNCTIONS_DIR if loop_functions_dir is None else loop_functions_dir,
        controller_library=A.DEFAULT_CONTROLLER_LIBRARY if controller_library is None else controller_library,
        all_walls=all_walls,
    )
    if output is None:
        sys.stdout.write(text)
        return
    try:
        output.write_text(text)
    except OSError as exc:
        raise PfsmError(f"{output}: cannot write ({exc.strerror})") from None
    err_console.print(f"wrote {output}", highlight=False, markup=False)


def register(app: typer.Typer) -> None:
    group = typer.Typer(help="Write pfsm's missions for other tools.", no_args_is_help=True)
    group.command("argos")(argos)
    app.add_typer(group, name="export")
