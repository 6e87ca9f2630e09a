"""Where simulations run: in the calling process, a local process pool, or a Dask cluster."""

from __future__ import annotations

import contextlib
import multiprocessing
import os
from collections.abc import Iterator
from concurrent.futures import Executor, ProcessPoolExecutor

from sim.errors import PfsmError


def default_workers() -> int:
    """The cores this process may use (its CPU affinity where the OS tells it, else every core)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # macOS, Windows
        return os.cpu_count() or 1


@contextlib.contextmanager
def make_executor(workers: int, scheduler: str | None = None) -> Iterator[Executor | None]:
    """None (serial) for one worker, a process pool for several, a Dask cluster's executor for --scheduler."""
    if scheduler is not None:
        try:
            from distributed import Client
        except ImportError:
            raise PfsmError("--scheduler needs Dask: pip install 'pfsm[dask]'") from None
        try:
            client = Client(scheduler, timeout=10)
        except OSError as exc:
            raise PfsmError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
        try:
            yield client.get_executor()
        finally:
            client.close()
    elif workers > 1:
        # forkserver: workers start from a clean process, safe with the progress display's threads
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("forkserver")) as pool:
            yield pool
    elif workers < 1:
        raise PfsmError(f"--workers must be at least 1, got {workers}")
    else:
        yield None
