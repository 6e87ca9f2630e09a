"""Shared pieces of the CLI commands: consoles and output helpers."""

from __future__ import annotations

import json
import sys
from typing import Any

from rich.console import Console

console = Console()  # results (stdout)
err_console = Console(stderr=True)  # progress, messages (stderr)


def print_json(data: Any) -> None:
    """Machine output: plain JSON on stdout, no rich markup."""
    sys.stdout.write(json.dumps(data, indent=2) + "\n")
