"""The design loop: exact budget, monotone acceptance, determinism (serial = parallel = Dask), resume."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pytest

from optimizer.search import SearchConfig, read_config, search
from sim.errors import PfsmError

# Tiny but real: the simulator runs 6 robots for 60 steps, 3 runs per FSM.
SMALL = dict(mission="aggregation", budget=15, top_k=2, neighbours=6, runs=3, steps=60, robots=6, seed=5,
             estimator="dwis")
PFSM = [sys.executable, "-m", "optimizer.cli"]


def events(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]


def _wait_for_measurements(out: Path, count: int, proc: subprocess.Popen, timeout: float = 300) -> None:
    """Block until the search in `out` has logged `count` measurements (a loaded CI machine may be slow)."""
    log = out / "events.jsonl"
    deadline = time.time() + timeout
    while not (log.exists() and log.read_text().count('"measure"') >= count):
        if proc.poll() is not None or time.time() > deadline:
            proc.kill()
            pytest.fail(f"the search did not log {count} measurements (exit code {proc.poll()})")
        time.sleep(0.05)


def test_budget_is_respected_exactly_and_acceptance_is_monotone(tmp_path):
    config = SearchConfig(**SMALL)
    result = search(config, tmp_path)
    log = events(tmp_path)
    charged = sum(e["charged_runs"] for e in log if e["event"] == "measure")
    assert charged == result.budget_used <= config.budget
    assert result.budget_used > config.budget - config.runs  # stopped only when no FSM fits any more
    run_files = list((tmp_path / "runs").rglob("*.npz"))
    measured = {e["fsm"] for e in log if e["event"] == "measure"}
    assert len(run_files) == len(measured) * config.runs
    current = log[1]["mean"]
    for e in log:
        if e["event"] == "decision":
            assert e["current_mean"] == current
            if e["accepted"]:
                assert e["mean"] > current
                current = e["mean"]
            else:
                assert e["mean"] <= current
    assert result.best_mean == max(e["mean"] for e in log if e["event"] == "measure")
    assert log[-1]["event"] == "end" and log[-1]["best_fsm"] == result.best_fsm
    # every simulated candidate was ranked: its prediction is in the neighbourhood event before it
    ranked = {c["fsm"]: c for e in log if e["event"] == "neighbourhood" for c in e["candidates"]}
    for e in log:
        if e["event"] == "measure" and e["role"] == "candidate":
            assert "prediction" in ranked[e["fsm"]]


def test_same_seed_same_search_serial_equals_parallel(tmp_path):
    config = SearchConfig(**SMALL)
    serial = search(config, tmp_path / "serial")
    with ProcessPoolExecutor(2) as pool:
        parallel = search(config, tmp_path / "parallel", executor=pool)
    assert serial == parallel
    assert events(tmp_path / "serial") == events(tmp_path / "parallel")


def test_dask_cluster_gives_the_same_search(tmp_path):
    distributed = pytest.importorskip("distributed")
    config = SearchConfig(**{**SMALL, "budget": 9})
    serial = search(config, tmp_path / "serial")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl, \
            distributed.Client(cl) as client:
        on_dask = search(config, tmp_path / "dask", executor=client.get_executor())
    assert serial == on_dask


@pytest.mark.parametrize("ranker", ["random", "all", "oracle"])
def test_baseline_rankers(tmp_path, ranker):
    config = SearchConfig(**{**SMALL, "estimator": ranker, "budget": 12, "neighbours": 3})
    result = search(config, tmp_path)
    log = events(tmp_path)
    candidates = [e for e in log if e["event"] == "measure" and e["role"] == "candidate"]
    if ranker == "all":  # the whole neighbourhood of iteration 1 is simulated
        assert len([e for e in candidates if e["iteration"] == 1]) == 3
    if ranker == "oracle":  # everything measured, only the top-k charged
        assert any(e["role"] == "oracle" for e in log if e["event"] == "measure")
    assert result.budget_used <= config.budget


def test_resume_after_a_crash_gives_the_same_result(tmp_path):
    args = ["search", "--mission", "aggregation", "--budget", "18", "--top-k", "2", "--neighbours", "6", "--runs",
            "3", "--steps", "60", "--robots", "6", "--seed", "11", "--json"]
    whole = subprocess.run([*PFSM, *args, "--out", str(tmp_path / "whole")], capture_output=True, text=True)
    assert whole.returncode == 0, whole.stderr
    expected = json.loads(whole.stdout)

    out = tmp_path / "crashed"
    proc = subprocess.Popen([*PFSM, *args, "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    _wait_for_measurements(out, 3, proc)  # then kill it hard
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert '"end"' not in (out / "events.jsonl").read_text()
    done_before = len(list((out / "runs").rglob("*.npz")))
    assert done_before >= 9

    resumed = subprocess.run([*PFSM, "search", "--resume", str(out), "--json"], capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr
    got = json.loads(resumed.stdout)
    for key in ("best_fsm", "best_mean", "budget_used", "iterations", "accepted", "reason"):
        assert got[key] == expected[key]
    assert events(out) == events(tmp_path / "whole")  # the log reads as if nothing happened


def test_ctrl_c_stops_cleanly_with_a_resume_hint(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen([*PFSM, "search", "--budget", "300", "--runs", "3", "--steps", "60", "--robots", "6",
                             "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for_measurements(out, 2, proc)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert f"pfsm search --resume {out}" in err
    assert "Traceback" not in err
    assert read_config(out).budget == 300


def test_bad_configurations():
    with pytest.raises(PfsmError, match="--budget 5 is smaller than --runs 30"):
        SearchConfig(budget=5)
    with pytest.raises(PfsmError, match="--top-k must be at least 1"):
        SearchConfig(top_k=0)
    with pytest.raises(PfsmError, match="unknown operator mix"):
        SearchConfig(mix="nope")
    with pytest.raises(PfsmError, match="--rank-by"):
        SearchConfig(rank_by="best")
    with pytest.raises(PfsmError, match="unknown search option"):
        SearchConfig.from_dict({"budgett": 3})
    with pytest.raises(PfsmError, match="--estimator 'dwiss': known are"):
        SearchConfig(estimator="dwiss")
    with pytest.raises(PfsmError, match="estimator dwis has no option window"):
        SearchConfig(estimator="dwis", estimator_options={"window": 3})
    with pytest.raises(PfsmError, match="ranker 'random' takes no estimator options"):
        SearchConfig(estimator="random", estimator_options={"gamma": 0.5})


def test_another_configuration_in_the_same_directory_is_refused(tmp_path):
    search(SearchConfig(**{**SMALL, "budget": 3}), tmp_path)
    with pytest.raises(PfsmError, match="holds a search with another configuration"):
        search(SearchConfig(**{**SMALL, "budget": 6}), tmp_path)


def test_cli_summary_and_toml_config(tmp_path):
    toml = tmp_path / "search.toml"
    toml.write_text('mission = "aggregation"\nbudget = 6\nruns = 3\nsteps = 60\nrobots = 6\nneighbours = 4\n')
    env = {**os.environ, "COLUMNS": "200"}
    done = subprocess.run([*PFSM, "search", "--config", str(toml), "--seed", "3", "--out", str(tmp_path / "o"),
                           "--json"], capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["budget_used"] == 6 and summary["mission"] == "aggregation"
    config = read_config(tmp_path / "o")
    assert (config.budget, config.seed, config.runs) == (6, 3, 3)
    bad = subprocess.run([*PFSM, "search", "--config", str(tmp_path / "missing.toml")], capture_output=True,
                         text=True)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1
