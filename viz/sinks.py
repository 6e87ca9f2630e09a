"""Where a recording goes: an .rrd file, a viewer spawned for it, a running viewer, or nowhere.

Without a sink nothing is recorded and `rerun` is not even imported, so the default path of a
command pays nothing for visualisation. Every recording is an explicit `RecordingStream` with its
own recording id (never rerun's process-global one), so recordings written from several worker
processes stay separate.
"""

from __future__ import annotations

import contextlib
import uuid
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import rerun as rr

APPLICATION_ID = "pfsm"
DEFAULT_PORT = 9876


def wants_recording(rrd: str | Path | None = None, spawn: bool = False, connect: str | None = None) -> bool:
    """Whether any sink is asked for (the CLI's `--rrd`, `--spawn`, `--connect`)."""
    return rrd is not None or spawn or connect is not None


def open_recording(
    rrd: str | Path | None = None, *, spawn: bool = False, connect: str | None = None,
    application_id: str = APPLICATION_ID, recording_id: str | None = None, name: str | None = None,
    port: int = DEFAULT_PORT,
) -> rr.RecordingStream | None:
    """A new recording streaming to every sink asked for, or None when none is (nothing recorded).

    `rrd` writes a file; `spawn` starts a viewer on `port` and streams to it; `connect` streams
    to a running viewer (`rerun+http://host:9876/proxy`). Sinks can be combined. The recording id
    is a fresh UUID unless given; `name` is shown in the viewer's recording list.
    """
    if not wants_recording(rrd, spawn, connect):
        return None
    import rerun as rr

    rec = rr.RecordingStream(application_id, recording_id=recording_id or str(uuid.uuid4()))
    sinks: list[rr.FileSink | rr.GrpcSink] = []
    if rrd is not None:
        Path(rrd).parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(rrd)))
    urls = []
    if spawn:
        rec.spawn(port=port, connect=False)
        urls.append(f"rerun+http://127.0.0.1:{port}/proxy")
    if connect is not None and connect not in urls:
        urls.append(connect)
    sinks += [rr.GrpcSink(url) for url in urls]
    rec.set_sinks(*sinks)
    if name is not None:
        rec.send_recording_name(name)
    return rec


def close_recording(rec: rr.RecordingStream | None) -> None:
    """Flush everything to the sinks and close them (writes the .rrd footer); None is a no-op.

    A viewer that cannot be reached makes the flush fail after a few seconds: that is a warning,
    not an error, since the file sink (if any) is complete by then.
    """
    if rec is None:
        return
    try:
        rec.flush()
    except RuntimeError as exc:
        warnings.warn(f"rerun: could not deliver the whole recording: {exc}", stacklevel=2)
    finally:
        rec.disconnect()


@contextlib.contextmanager
def recording(
    rrd: str | Path | None = None, *, spawn: bool = False, connect: str | None = None, **options: object,
) -> Iterator[rr.RecordingStream | None]:
    """`open_recording` as a context manager that closes the recording on exit (None: no sink)."""
    rec = open_recording(rrd, spawn=spawn, connect=connect, **options)  # type: ignore[arg-type]
    try:
        yield rec
    finally:
        close_recording(rec)
