"""The search's event log (`EventLog`): append-only JSON lines, checked event by event on resume, and the
configuration a log stores (`read_config`)."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from optimizer.config import SearchConfig
from sim.errors import PfsmError
from sim.version import SIMULATOR_VERSION

LOG_VERSION = 2
#: options added to SearchConfig after logs of this LOG_VERSION were written, with the value that reproduces how
#: those searches ran: `--resume` of an older log continues the search it started, whatever the default is now
ADDED_FIELDS: dict[str, Any] = {"share_pool": "invisible"}


class EventLog:
    """Append-only JSON lines; on resume, replayed events already in the file are checked, not rewritten.

    A trailing `paused` event (a stop by --time-limit) is dropped on reading: the resumed search
    continues from where it paused.
    """

    def __init__(self, path: Path, listener: Callable[[dict], None] | None = None) -> None:
        self.path = path
        self.listener = listener
        self.existing: list[dict] = []
        if path.exists():
            lines = path.read_text().splitlines()
            for n, line in enumerate(lines, 1):
                try:
                    self.existing.append(json.loads(line))
                except json.JSONDecodeError:
                    if n == len(lines):  # a line cut by a crash: drop it, it will be replayed
                        break
                    raise PfsmError(f"{path}:{n}: corrupt event log line") from None
            while self.existing and self.existing[-1].get("event") == "paused":
                self.existing.pop()
            with open(path, "w") as fh:  # rewrite without a possibly cut last line
                fh.writelines(json.dumps(e) + "\n" for e in self.existing)
        self.count = 0
        self._fh = open(path, "a")  # noqa: SIM115 (kept open for the search's lifetime)

    def emit(self, event: dict) -> None:
        if self.count < len(self.existing):
            if self.existing[self.count] != event:
                raise PfsmError(f"{self.path}: the search replayed differently from its log at event "
                                f"{self.count + 1} ({event.get('event')}); was the code changed?")
        else:
            self._fh.write(json.dumps(event) + "\n")
            self._fh.flush()
        self.count += 1
        if self.listener is not None:
            self.listener(event)

    def close(self) -> None:
        self._fh.close()


def chain(*listeners: Callable[[dict[str, Any]], None] | None) -> Callable[[dict[str, Any]], None]:
    """One event listener calling each given listener in turn (None entries are skipped)."""
    active = [listener for listener in listeners if listener is not None]

    def call(event: dict[str, Any]) -> None:
        for listener in active:
            listener(event)

    return call


def read_config(out_dir: str | Path) -> SearchConfig:
    """The configuration stored in a run directory's log (for `--resume`)."""
    out_dir = Path(out_dir)
    path = out_dir / "events.jsonl"
    try:
        first = json.loads(path.read_text().splitlines()[0])
    except (OSError, IndexError, json.JSONDecodeError):
        raise PfsmError(f"{out_dir}: no search log to resume (events.jsonl missing or empty)") from None
    if first.get("event") != "start" or first.get("version") != LOG_VERSION:
        raise PfsmError(f"{path}: not a pfsm search log of version {LOG_VERSION}")
    written_by = first.get("simulator", 1)  # logs before the field were version 1's
    if written_by != SIMULATOR_VERSION:
        raise PfsmError(f"{path}: its runs come from pfsm's simulator version {written_by}, and this pfsm's is "
                        f"{SIMULATOR_VERSION} (docs/simulator.md): runs of the two do not mix; start a new search")
    return SearchConfig.from_dict({**ADDED_FIELDS, **first["config"]})
