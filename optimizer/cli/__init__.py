"""The `pfsm` command line: one typer app; each command group lives in its own module.

Every `PfsmError` (bad FSM text, trace file, option) becomes one line on stderr and exit code 2.
"""

from __future__ import annotations

import sys

import typer

from optimizer.cli import estimate_cmd, experiment_cmd, export_cmd, fsm_cmd, search_cmd, simulate_cmd
from optimizer.cli._common import err_console
from sim.errors import PfsmError

app = typer.Typer(
    name="pfsm",
    help="Design AutoMoDe-style PFSM swarm controllers: simulate, estimate, search, export.",
    rich_markup_mode="rich",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
fsm_cmd.register(app)
simulate_cmd.register(app)
search_cmd.register(app)
estimate_cmd.register(app)
experiment_cmd.register(app)
export_cmd.register(app)


def main(argv: list[str] | None = None) -> None:
    """Entry point of the `pfsm` console script."""
    command = typer.main.get_command(app)
    try:
        command.main(args=argv, prog_name="pfsm", standalone_mode=True)
    except PfsmError as exc:
        err_console.print(f"[bold red]error:[/] {exc}", highlight=False, markup=True, soft_wrap=True)
        sys.exit(2)
