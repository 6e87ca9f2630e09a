"""The CLI a researcher can hold in their head: one meaning per short flag, a short first panel for search."""

from __future__ import annotations

from typing import Any

import typer

from optimizer.cli import app
from optimizer.executors import default_workers


def _commands(group: Any, prefix: str = "") -> dict[str, Any]:
    found: dict[str, Any] = {}
    for name, command in group.commands.items():
        if hasattr(command, "commands"):  # a group (typer ships its own click)
            found |= _commands(command, f"{prefix}{name} ")
        else:
            found[f"{prefix}{name}"] = command
    return found


COMMANDS = _commands(typer.main.get_command(app))


def test_every_short_flag_means_one_option_in_every_command():
    meaning: dict[str, set[str]] = {}
    for command in COMMANDS.values():
        for param in (p for p in command.params if p.param_type_name == "option"):
            longs = [o for o in param.opts if o.startswith("--")]
            for short in (o for o in param.opts if not o.startswith("--")):
                meaning.setdefault(short, set()).add(longs[0])
    assert {short: names for short, names in meaning.items() if len(names) > 1} == {}
    assert meaning["-m"] == {"--mission"} and meaning["-j"] == {"--workers"} and meaning["-s"] == {"--seed"}


def test_the_common_options_have_their_short_flag_wherever_they_exist():
    short_of = {"--mission": "-m", "--workers": "-j", "--seed": "-s", "--out": "-o", "--runs": "-n",
                "--estimator": "-e", "--option": "-O"}
    for name, command in COMMANDS.items():
        for param in command.params:
            for long, short in short_of.items():
                if long in param.opts:
                    assert short in param.opts, f"pfsm {name} {long} lacks {short}"


def test_search_s_first_panel_holds_what_a_user_needs_first():
    first = {p.opts[0] for p in COMMANDS["search"].params if getattr(p, "rich_help_panel", None) is None}
    assert {"--mission", "--budget", "--seed", "--workers", "--out", "--rrd", "--initial", "--time-limit",
            "--config"} <= first
    assert len(first) <= 15 and "--share-pool" not in first and "--rank-by" not in first


def test_workers_default_to_the_machine_s_cores():
    for name in ("search", "simulate", "experiment prediction"):
        (workers,) = [p for p in COMMANDS[name].params if p.name == "workers"]
        assert workers.default == default_workers() >= 1
