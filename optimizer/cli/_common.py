"""Shared pieces of the CLI commands: consoles and output helpers."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any

from rich.console import Console

from sim.errors import FSMError, PfsmError
from sim.fsm import FSM, parse_fsm

# Piped output (no terminal, no COLUMNS) gets wide lines rather than rich's 80 columns.
_WIDTH = None if sys.stdout.isatty() or "COLUMNS" in os.environ else 160
console = Console(width=_WIDTH)  # results (stdout)
err_console = Console(stderr=True)  # progress, messages (stderr)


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


def read_fsm_file(path: Path, **parse_options: Any) -> list[tuple[str, FSM]]:
    """The FSMs of a file, one per line (blank lines and `#` comments skipped), each with its `file:line`.

    Any problem (unreadable file, no FSM, an invalid line) raises one error naming the file and line.
    """
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise PfsmError(f"{path}: cannot read ({exc.strerror})") from None
    out = []
    for n, line in enumerate(lines, 1):
        if line.strip() and not line.lstrip().startswith("#"):
            try:
                out.append((f"{path}:{n}", parse_fsm(line, **parse_options)))
            except FSMError as exc:
                raise FSMError(f"{path}:{n}: {exc}") from None
    if not out:
        raise FSMError(f"{path}: no FSM in the file")
    return out
