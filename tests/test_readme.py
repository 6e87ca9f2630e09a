"""The README's commands and tables stay true: every `pfsm` line of its code blocks parses, and its missions
table lists the registry's missions."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest
import typer

from optimizer.cli import app
from sim.missions import mission_names

README = (Path(__file__).parents[1] / "README.md").read_text()
BLOCKS = "\n".join(re.findall(r"```sh\n(.*?)```", README, re.S))
LINES = [line.split("#")[0].strip() for line in BLOCKS.splitlines() if line.startswith("pfsm ")]


def test_the_readme_has_its_tour():
    assert {line.split()[1] for line in LINES} >= {"simulate", "search", "export"}
    assert README.index("make run") < 1000  # on the first screen and len(README.splitlines()) <= 200


@pytest.mark.parametrize("line", LINES)
def test_every_pfsm_line_of_the_readme_parses(line):
    words = shlex.split(line)[1:]
    command = typer.main.get_command(app)
    with command.make_context("pfsm", list(words), resilient_parsing=False) as ctx:
        while hasattr(ctx.command, "commands") and _left(ctx):
            name, *rest = _left(ctx)
            sub = ctx.command.get_command(ctx, name)
            assert sub is not None, f"pfsm has no command {name!r} ({line})"
            ctx = sub.make_context(name, rest, parent=ctx)


def _left(ctx) -> list[str]:
    """The words a group's context left for its subcommand (click renamed the attribute between versions)."""
    protected = getattr(ctx, "protected_args", None)
    return [*(protected if protected is not None else getattr(ctx, "_protected_args", [])), *ctx.args]


def test_the_missions_table_is_the_registry():
    rows = re.findall(r"^\| `([a-z]+)` \|", README, re.M)
    assert sorted(rows) == sorted(mission_names())
