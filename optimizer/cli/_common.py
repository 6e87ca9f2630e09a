"""Shared pieces of the CLI commands: consoles and output helpers."""

from __future__ import annotations

import json
import os
import sys
from typing import Any

from rich.console import Console

# Piped output (no terminal, no COLUMNS) gets wide lines rather than rich's 80 columns.
_WIDTH = None if sys.stdout.isatty() or "COLUMNS" in os.environ else 160
console = Console(width=_WIDTH)  # results (stdout)
err_console = Console(stderr=True)  # progress, messages (stderr)


def print_json(data: Any) -> None:
    """Machine output: plain JSON on stdout, no rich markup."""
    sys.stdout.write(json.dumps(data, indent=2) + "\n")
