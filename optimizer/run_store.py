"""Completed runs on disk (`RunStore`): every score appended to scores.jsonl, traces as .npz, each run stored whole
or not at all, so a killed search loses no completed simulation."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import signal
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from sim.trace import Trace, TraceSet


@contextlib.contextmanager
def _ctrl_c_deferred() -> Iterator[None]:
    """Hold a Ctrl-C (SIGINT) until the block is done, then raise it: a run is stored whole or not at all.

    A KeyboardInterrupt inside numpy's zip writer made the writer's cleanup raise a ValueError in its
    place, so the CLI printed a traceback instead of its resume hint. Only the main thread can set a
    signal handler; elsewhere the block runs as it is.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[tuple[int, Any]] = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: caught.append((signum, frame)))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught and callable(previous):
        previous(*caught[0])  # Python's default handler raises KeyboardInterrupt here
    elif caught and previous == signal.SIG_DFL:
        signal.raise_signal(signal.SIGINT)


class RunStore:
    """Completed runs on disk: every score in `scores.jsonl` (appended, flushed), traces in `runs/<key>/<seed>.npz`.

    A trace is kept only while its FSM may still become the current one: `prune` deletes the
    traces of an FSM that lost (its scores stay), so a long search needs disk for its currents only.
    """

    def __init__(self, root: Path, mission: str, steps: int, robots: int) -> None:
        self.root, self.mission, self.steps, self.robots = root, mission, steps, robots
        self._scores: dict[tuple[str, int], float] = {}
        self._replayed: set[tuple[str, int]] = set()  # runs read off another FSM's trace (sim.replay), not simulated
        path = root / "scores.jsonl"
        root.mkdir(parents=True, exist_ok=True)
        if path.exists():
            for line in path.read_text().splitlines():
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError:  # a line cut by a crash: its run is redone (or read from its .npz)
                    continue
                self._scores[(rec["key"], rec["seed"])] = rec["score"]
                if rec.get("replayed"):
                    self._replayed.add((rec["key"], rec["seed"]))
        self._fh = open(path, "a")  # noqa: SIM115 (kept open for the search's lifetime)

    def key(self, fsm_text: str) -> str:
        return hashlib.sha256(f"{fsm_text}|{self.mission}|{self.steps}|{self.robots}".encode()).hexdigest()[:20]

    def _path(self, fsm_text: str, seed: int) -> Path:
        return self.root / "runs" / self.key(fsm_text) / f"{seed}.npz"

    def score(self, fsm_text: str, seed: int) -> float | None:
        found = self._scores.get((self.key(fsm_text), seed))
        if found is None:  # killed between writing a trace and its score line
            trace = self.trace(fsm_text, seed)
            if trace is not None:
                self._append(fsm_text, seed, trace.score)
                return trace.score
        return found

    def trace(self, fsm_text: str, seed: int) -> Trace | None:
        path = self._path(fsm_text, seed)
        if not path.exists():
            return None
        return TraceSet.load(path, fsm=fsm_text, mission=self.mission).run(0)

    def replayed(self, fsm_text: str, seed: int) -> bool:
        return (self.key(fsm_text), seed) in self._replayed

    def put(self, fsm_text: str, seed: int, trace: Trace, keep_trace: bool = True, replayed: bool = False) -> None:
        with _ctrl_c_deferred():
            self._put(fsm_text, seed, trace, keep_trace, replayed)

    def _put(self, fsm_text: str, seed: int, trace: Trace, keep_trace: bool, replayed: bool) -> None:
        if replayed:  # the score line first: a kill before the trace is written loses only the trace, which
            self._append(fsm_text, seed, trace.score, replayed)  # `_Measurer.traces` simulates (identical)
        if keep_trace:
            path = self._path(fsm_text, seed)
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(".tmp")
            TraceSet.from_traces(fsm_text, self.mission, [trace]).save(tmp)
            os.replace(tmp, path)  # atomic: a crash never leaves a half-written run behind
        if not replayed:
            self._append(fsm_text, seed, trace.score)

    def _append(self, fsm_text: str, seed: int, score: float, replayed: bool = False) -> None:
        key = self.key(fsm_text)
        self._scores[(key, seed)] = score
        record = {"key": key, "seed": seed, "score": score}
        if replayed:
            self._replayed.add((key, seed))
            record["replayed"] = True
        self._fh.write(json.dumps(record) + "\n")
        self._fh.flush()

    def prune(self, fsm_text: str) -> None:
        shutil.rmtree(self.root / "runs" / self.key(fsm_text), ignore_errors=True)

    def close(self) -> None:
        self._fh.close()
