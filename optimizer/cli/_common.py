"""Shared pieces of the CLI commands: consoles and output helpers."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any

from rich.console import Console

from optimizer.executors import make_executor
from sim.errors import FSMError, PfsmError
from sim.fsm import FSM, parse_fsm

__all__ = ["MISSION_HELP", "STEPS_HELP", "console", "err_console", "make_executor", "parse_key_value", "print_json",
           "read_fsm_file", "read_fsm_lines"]

# Piped output (no terminal, no COLUMNS) gets wide lines rather than rich's 80 columns.
_WIDTH = None if sys.stdout.isatty() or "COLUMNS" in os.environ else 160
console = Console(width=_WIDTH)  # results (stdout)
err_console = Console(stderr=True)  # progress, messages (stderr)


#: the --mission help of every command (a test keeps it equal to sim.missions.mission_names(); importing that
#: here would load numba for `pfsm --help`)
MISSION_HELP = ("aac, aggregation, cfa, foraging, lcn, shelter, spc, or module:ClassName for a mission of your own "
                "(docs/missions.md).")
STEPS_HELP = "Control steps per run, 0.1 s each (default: the mission's, 1200 for aac, cfa, lcn and spc, else 2500)."


def print_json(data: Any) -> None:
    """Machine output: plain JSON on stdout, no rich markup."""
    sys.stdout.write(json.dumps(data, indent=2) + "\n")


def parse_key_value(text: str) -> tuple[str, Any]:
    """KEY=VALUE with VALUE read as None, a bool, an int, a float or else a string."""
    if "=" not in text:
        raise PfsmError(f"--option {text!r}: expected KEY=VALUE, e.g. gamma=0.95")
    key, raw = (part.strip() for part in text.split("=", 1))
    lowered = raw.lower()
    if lowered in ("none", "null"):
        return key, None
    if lowered in ("true", "false"):
        return key, lowered == "true"
    for kind in (int, float):
        try:
            return key, kind(raw)
        except ValueError:
            pass
    return key, raw


def read_fsm_lines(path: Path, **parse_options: Any) -> tuple[list[tuple[str, FSM]], list[str]]:
    """The FSMs of a file, one per line (blank lines and `#` comments skipped), each with its `file:line`,
    and a one-line message for each line that does not parse (so the good lines can still run)."""
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise PfsmError(f"{path}: cannot read ({exc.strerror})") from None
    fsms, errors = [], []
    for n, line in enumerate(lines, 1):
        if line.strip() and not line.lstrip().startswith("#"):
            try:
                fsms.append((f"{path}:{n}", parse_fsm(line, **parse_options)))
            except FSMError as exc:
                errors.append(f"{path}:{n}: {exc}")
    if not fsms and not errors:
        raise FSMError(f"{path}: no FSM in the file")
    return fsms, errors


def read_fsm_file(path: Path, **parse_options: Any) -> list[tuple[str, FSM]]:
    """The FSMs of a file, as `read_fsm_lines`; any problem raises one error naming the file and line."""
    fsms, errors = read_fsm_lines(path, **parse_options)
    if errors:
        raise FSMError(errors[0])
    return fsms
