"""The live path: a search streamed with --connect to a real rerun server process arrives whole."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.rrd_reader import load_rrd

RERUN = Path(sys.executable).with_name("rerun")
PFSM = [sys.executable, "-m", "optimizer.cli"]
SEARCH = ["search", "--mission", "aggregation", "--budget", "9", "--top-k", "2", "--neighbours", "4", "--runs", "3",
          "--steps", "40", "--robots", "5", "--seed", "3", "--population", "3", "--test-runs", "2", "--json"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_listening(port: int, proc: subprocess.Popen, timeout: float = 30) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.stderr.read()
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.2)
    pytest.fail(f"rerun server did not listen on port {port}")


@pytest.mark.skipif(not RERUN.exists(), reason="the rerun viewer binary is not installed")
@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # a saved live stream has no footer
def test_a_search_streamed_to_a_rerun_server_arrives_as_recorded(tmp_path):
    port = _free_port()
    live = tmp_path / "live.rrd"
    # A real rerun process: its gRPC server takes the SDK's stream and saves what arrives.
    server = subprocess.Popen([str(RERUN), "--port", str(port), "--save", str(live)],
                              # SIGINT stops it even when the test runner ignores SIGINT (a shell's background job)
                              preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_listening(port, server)
        streamed = subprocess.run([*PFSM, *SEARCH, "--out", str(tmp_path / "a"),
                                   "--connect", f"rerun+http://127.0.0.1:{port}/proxy"],
                                  capture_output=True, text=True, timeout=300)
        assert streamed.returncode == 0, streamed.stderr
    finally:
        time.sleep(1)
        server.send_signal(signal.SIGINT)
        try:
            server.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            server.kill()  # leave no server behind, then fail
            raise
    saved = subprocess.run([*PFSM, *SEARCH, "--out", str(tmp_path / "b"), "--rrd", str(tmp_path / "file.rrd")],
                           capture_output=True, text=True, timeout=300)
    assert saved.returncode == 0, saved.stderr
    got, want = load_rrd(live), load_rrd(tmp_path / "file.rrd")
    assert got.application_ids == ["pfsm_search"]
    assert got.blueprints >= 1  # the layout came with the stream
    assert set(got.entities) == set(want.entities)
    for path, entity in want.entities.items():
        assert dict(got.entities[path].rows) == dict(entity.rows), path
    assert "search ended" in got["search/log"].columns["TextLog:text"][-1][0]
