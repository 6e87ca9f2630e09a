"""The recording options shared by the commands that can record a rerun .rrd (`--rrd`, `--spawn`, `--connect`).

Without them `viz.recording` yields None and rerun is never imported.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from sim.errors import PfsmError
from viz.sinks import wants_recording

__all__ = ["SIMULATE_APPLICATION_ID", "SEARCH_APPLICATION_ID", "RrdOption", "SpawnOption", "ConnectOption",
           "check_sink_options", "cli_recording", "wants_recording"]

if TYPE_CHECKING:
    import rerun as rr

RrdOption = Annotated[Path | None, typer.Option(
    "--rrd", help="Write a rerun recording to this .rrd file (open it with: rerun FILE).", rich_help_panel="Recording")]
SpawnOption = Annotated[bool, typer.Option(
    "--spawn", help="Open a rerun viewer and stream the recording to it.", rich_help_panel="Recording")]
ConnectOption = Annotated[str | None, typer.Option(
    "--connect", help="Stream the recording to a running rerun viewer, e.g. rerun+http://127.0.0.1:9876/proxy.",
    rich_help_panel="Recording")]


SIMULATE_APPLICATION_ID = "pfsm_simulate"
SEARCH_APPLICATION_ID = "pfsm_search"
GRPC_SCHEMES = ("rerun://", "rerun+http://", "rerun+https://")


def check_sink_options(rrd: Path | None, connect: str | None) -> None:
    """Catch a bad --rrd or --connect before a long computation, without importing rerun."""
    if connect is not None and not connect.startswith(GRPC_SCHEMES):
        raise PfsmError(f"--connect {connect}: not a rerun viewer URL (expected rerun+http://HOST:PORT/proxy)")
    if rrd is not None:
        if rrd.is_dir():
            raise PfsmError(f"--rrd {rrd}: is a directory")
        parent = rrd.resolve().parent
        while not parent.exists():
            parent = parent.parent
        if not os.access(parent, os.W_OK):
            raise PfsmError(f"--rrd {rrd}: cannot write in {parent}")


@contextlib.contextmanager
def cli_recording(rrd: Path | None, spawn: bool, connect: str | None, name: str,
                  application_id: str) -> Iterator[rr.RecordingStream | None]:
    """The recording the options ask for (None: no option given); sink problems become a PfsmError.

    Each command has its own application id: the viewer keeps one layout (blueprint) per id.
    """
    from viz.sinks import close_recording, open_recording

    if not wants_recording(rrd, spawn, connect):
        yield None
        return
    check_sink_options(rrd, connect)
    what = f"--rrd {rrd}" if rrd is not None else f"--connect {connect}" if connect is not None else "--spawn"
    try:
        rec = open_recording(rrd, spawn=spawn, connect=connect, name=name, application_id=application_id)
    except (OSError, RuntimeError, ValueError) as exc:
        raise PfsmError(f"{what}: cannot record ({exc})") from None
    try:
        yield rec
    finally:
        close_recording(rec)
