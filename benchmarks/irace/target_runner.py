#!/usr/bin/env python3
"""irace's target runner: forward command lines to the pfsm worker, print the costs it answers.

    target_runner.py <config id> <instance id> <seed> <instance> <switches...>   (irace's plain call)
    target_runner.py --batch < lines      (one call a line; run_irace.py's targetRunnerParallel)

Standard library only, so `python -S -E` starts it in ~20 ms. The worker's socket is in the
environment variable PFSM_IRACE_SOCKET (see worker.py).
"""

import json
import os
import socket
import sys


def main() -> int:
    calls = [line.split() for line in sys.stdin if line.strip()] if sys.argv[1:] == ["--batch"] else [sys.argv[1:]]
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as conn:
        conn.connect(os.environ["PFSM_IRACE_SOCKET"])
        conn.sendall(b"".join(json.dumps(call).encode() + b"\n" for call in calls))
        conn.shutdown(socket.SHUT_WR)
        replies = conn.makefile().read().splitlines()
    if len(replies) != len(calls) or any(reply.startswith("error") for reply in replies):
        print("\n".join(replies) or "error: the worker closed the connection", file=sys.stderr)
        return 1
    print("\n".join(replies))
    return 0


if __name__ == "__main__":
    sys.exit(main())
