"""Shared pieces of the CLI commands: consoles and output helpers."""

from __future__ import annotations

import json
import os
import sys
from typing import Any

from rich.console import Console

from sim.errors import PfsmError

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
