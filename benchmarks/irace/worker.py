"""The persistent pfsm worker that answers irace's target-runner calls.

`target_runner.py`, started by irace, forwards the command lines of a batch of runs (or of one
run) over a unix socket; the worker simulates each FSM once, 2 runs at once, and answers each
cost, the NEGATED score (irace minimises). Every completed simulation is appended to a cache
file, keyed by (canonical FSM, simulator seed, mission, steps, robots), so a restarted irace
(same seed, same replay) gets the runs it already paid for from the cache.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import socketserver
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from sim import SimJob, emit_fsm, parse_fsm, run_job

SOCKET_ENV = "PFSM_IRACE_SOCKET"  # where target_runner.py finds the worker

CacheKey = tuple[str, int, str, int, int]  # canonical fsm, sim seed, mission, steps, robots


@dataclass(frozen=True)
class Setup:
    """What every run of one irace shares."""

    mission: str
    steps: int
    robots: int


def parse_call(args: Sequence[str]) -> tuple[str, int]:
    """(canonical FSM, simulator seed) of irace's target-runner arguments.

    irace passes: configuration id, instance id, seed, instance, then the switches. The seed
    irace draws for each (instance, repetition) is the simulator seed.
    """
    if len(args) < 5:
        raise ValueError(f"expected <config> <instance id> <seed> <instance> <switches...>, got {list(args)}")
    fsm = emit_fsm(parse_fsm(" ".join(args[4:]), strict=True), with_id=False)
    return fsm, int(args[2])


class Cache:
    """Completed runs, one JSON line each, appended and flushed as they complete."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._scores: dict[CacheKey, float] = {}
        self._lock = threading.Lock()
        text = path.read_text() if path.exists() else ""
        for line in text.splitlines():
            try:
                row = json.loads(line)
            except json.JSONDecodeError:  # a line cut short by a kill
                continue
            self._scores[(row["fsm"], row["seed"], row["mission"], row["steps"], row["robots"])] = row["score"]
        self._file = path.open("a")
        if text and not text.endswith("\n"):
            self._file.write("\n")

    def __len__(self) -> int:
        return len(self._scores)

    def get(self, key: CacheKey) -> float | None:
        with self._lock:
            return self._scores.get(key)

    def __getitem__(self, key: CacheKey) -> float:
        with self._lock:
            return self._scores[key]

    def put(self, key: CacheKey, score: float) -> None:
        fsm, seed, mission, steps, robots = key
        row = {"fsm": fsm, "seed": seed, "mission": mission, "steps": steps, "robots": robots, "score": score}
        with self._lock:
            self._scores[key] = score
            self._file.write(json.dumps(row) + "\n")
            self._file.flush()

    def close(self) -> None:
        self._file.close()


def _exit_with_parent(parent: int) -> None:
    """Pool initializer: a pool process ends itself once the worker is gone (e.g. SIGKILLed)."""
    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


def _score(key: CacheKey) -> tuple[CacheKey, float]:
    fsm, seed, mission, steps, robots = key
    return key, run_job(SimJob(fsm, mission, seed, steps, robots)).score


class Worker:
    """A unix-socket server: one thread per connection, `processes` simulations at once.

    A connection sends one or more target-runner command lines (a JSON list of arguments a
    line), closes its sending side, and reads back one cost a line, in the same order.
    """

    def __init__(self, socket_path: Path, cache: Cache, setup: Setup, processes: int = 2) -> None:
        self.cache, self.setup = cache, setup
        self.computed = self.cached = 0  # runs simulated / answered from the cache by this worker
        self._count_lock = threading.Lock()
        run_job(SimJob("--nstates 1 --s0 1", setup.mission, 0, 1, 2))  # compile numba before forking
        self._pool = multiprocessing.get_context("fork").Pool(processes, _exit_with_parent, (os.getpid(),))
        socket_path.unlink(missing_ok=True)
        worker = self

        class Handler(socketserver.StreamRequestHandler):
            def handle(self) -> None:
                try:
                    reply = "".join(f"{cost!r}\n" for cost in worker.costs([json.loads(line) for line in self.rfile]))
                except Exception as exc:  # the target runner reports it to irace, which stops
                    reply = f"error: {type(exc).__name__}: {exc}\n"
                self.wfile.write(reply.encode())

        self._server = socketserver.ThreadingUnixStreamServer(str(socket_path), Handler)
        self._server.daemon_threads = True
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True)
        self._thread.start()
        self.socket_path = socket_path

    def costs(self, calls: Sequence[Sequence[str]]) -> list[float]:
        """irace's costs of target-runner calls: minus each run's score, simulated unless it is in the cache."""
        setup = self.setup
        keys: list[CacheKey] = [(fsm, seed, setup.mission, setup.steps, setup.robots)
                                for fsm, seed in map(parse_call, calls)]
        todo = [key for key in dict.fromkeys(keys) if self.cache.get(key) is None]
        for key, score in self._pool.imap_unordered(_score, todo):
            self.cache.put(key, score)  # as each run completes, so that a kill loses none
        with self._count_lock:
            self.computed += len(todo)
            self.cached += len(keys) - len(todo)
        return [-self.cache[key] for key in keys]

    def close(self) -> None:
        self._server.shutdown()
        self._server.server_close()
        self.socket_path.unlink(missing_ok=True)
        self._pool.terminate()
        self._pool.join()
        self.cache.close()
