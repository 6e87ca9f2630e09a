"""`pfsm fsm check`: validate FSM strings and show them as tables."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from optimizer.cli._common import console, print_json, read_fsm_file
from sim.errors import FSMError
from sim.fsm import FSM, emit_fsm, parse_fsm

_BEHAVIOUR_PARAM_NAME = {0: "rwm", 4: "att", 5: "rep"}


def fsm_to_dict(fsm: FSM) -> dict:
    """A JSON-friendly description of an FSM (also the `--json` output of `pfsm fsm check`)."""
    return {
        "id": fsm.id,
        "fsm": emit_fsm(fsm, with_id=False),
        "states": [
            {
                "index": i,
                "behaviour": state.behaviour.name.lower(),
                "behaviour_code": int(state.behaviour),
                "param": state.param,
                "transitions": [
                    {"target": tr.target, "condition": tr.condition.name.lower(),
                     "condition_code": int(tr.condition), "p": tr.p, "w": tr.w}
                    for tr in state.transitions
                ],
            }
            for i, state in enumerate(fsm.states)
        ],
    }


def _condition_params(p: float, w: float | None) -> str:
    return f"beta={p:g}" if w is None else f"xi={int(p)} eta={w:g}"


def _fsm_table(fsm: FSM) -> Table:
    title = f"FSM {fsm.id}" if fsm.id is not None else "FSM"
    table = Table(title=f"{title}: {fsm.n_states} state(s)", title_justify="left")
    for column in ("state", "behaviour", "param", "#", "to", "condition", "condition params"):
        table.add_column(column, overflow="fold")
    for i, state in enumerate(fsm.states):
        param = "" if state.param is None else f"{_BEHAVIOUR_PARAM_NAME[int(state.behaviour)]}={state.param:g}"
        name = f"{i} (initial)" if i == 0 else str(i)
        rows = [(str(j), str(tr.target), tr.condition.name.lower().replace("_", " "),
                 _condition_params(tr.p, tr.w))
                for j, tr in enumerate(state.transitions)] or [("", "", "", "")]
        for k, row in enumerate(rows):
            head = (name, state.behaviour.name.lower().replace("_", "-"), param) if k == 0 else ("", "", "")
            table.add_row(*head, *row, end_section=k == len(rows) - 1)
    return table


def check(
    text: Annotated[str | None, typer.Argument(help="An AutoMoDe --fsm-config string (quote it).")] = None,
    file: Annotated[Path | None, typer.Option("--fsm-file", "-f", "--file", help="A file with one FSM per line.")]
    = None,
    strict: Annotated[bool, typer.Option(help="Enforce the irace domain of Vanilla/Chocolate (<= 4 states).")]
    = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON instead of tables.")] = False,
) -> None:
    """Validate FSM strings; print their states, behaviours, parameters and transitions."""
    if (text is None) == (file is None):
        raise FSMError("give exactly one of TEXT or --file")
    if file is not None:
        fsms = [fsm for _, fsm in read_fsm_file(file, strict=strict)]
    else:
        fsms = [parse_fsm(text, strict=strict)]
    if as_json:
        print_json([fsm_to_dict(f) for f in fsms] if file is not None else fsm_to_dict(fsms[0]))
        return
    for fsm in fsms:
        console.print(_fsm_table(fsm))
        console.print(emit_fsm(fsm), highlight=False, soft_wrap=True)
        console.print()


def register(app: typer.Typer) -> None:
    fsm_app = typer.Typer(help="Validate and show FSMs.", no_args_is_help=True)
    # FSM strings start with "--": let them through as the TEXT argument.
    fsm_app.command("check", context_settings={"ignore_unknown_options": True})(check)
    app.add_typer(fsm_app, name="fsm")
