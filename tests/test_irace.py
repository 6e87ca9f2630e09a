"""The irace arm of the search benchmark (benchmarks/irace): parameter file, worker, a tiny irace run.

Tests that need R and irace are skipped where `Rscript` or the irace package is missing.
"""

from __future__ import annotations

import json
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from benchmarks.irace.params import chocolate_params, command_line, parameters_text, sample_uniform
from benchmarks.irace.run_irace import run_irace, trajectory
from benchmarks.irace.worker import SOCKET_ENV, Cache, Setup, Worker
from sim import SimJob, emit_fsm, parse_fsm, run_job
from sim.fsm import _BEHAVIOUR_PARAM, _FLAG, IRACE_MAX_STATES, MAX_TRANSITIONS

IRACE_DIR = Path(__file__).resolve().parents[1] / "benchmarks" / "irace"


def _has_irace() -> bool:
    if shutil.which("Rscript") is None:
        return False
    return subprocess.run(["Rscript", "-e", "library(irace)"], capture_output=True).returncode == 0


needs_irace = pytest.mark.skipif(not _has_irace(), reason="needs Rscript and the irace R package")


def _switches(text: str) -> list[str]:
    return [line.split('"')[1].strip() for line in text.splitlines() if not line.startswith("#")]


def test_parameter_file_declares_every_flag_of_the_grammar() -> None:
    n = IRACE_MAX_STATES
    expected = {"--nstates"}
    for i in range(n):
        expected |= {f"--s{i}", f"--n{i}"} | {f"--{flag}{i}" for flag, *_ in _BEHAVIOUR_PARAM.values()}
        expected |= {f"--{f}{i}x{j}" for f in "ncpw" for j in range(MAX_TRANSITIONS)}
    switches = _switches(parameters_text())
    assert set(switches) == expected
    assert all(_FLAG.match(s) for s in switches)
    assert len(switches) == len(expected) + n * MAX_TRANSITIONS  # --p<i>x<j>: beta (P) and xi (B)
    assert len({p.name for p in chocolate_params()}) == len(switches)
    assert re.search(r'^N2x1 +"--n2x1 " +i +\(0, "NumStates-2"\) +\| NumConnections2 > 1$', parameters_text(), re.M)


def test_uniform_samples_of_the_domain_parse_strictly() -> None:
    rng = random.Random(0)
    sizes = set()
    for _ in range(300):
        fsm = parse_fsm(command_line(sample_uniform(rng)), strict=True)
        sizes.add(fsm.n_states)
    assert sizes == set(range(1, IRACE_MAX_STATES + 1))


@needs_irace
def test_irace_reads_the_parameter_file_and_its_samples_parse_strictly(tmp_path: Path) -> None:
    (tmp_path / "parameters.txt").write_text(parameters_text())
    script = ('suppressPackageStartupMessages(library(irace)); set.seed(3)\n'
              'p <- readParameters("parameters.txt", digits = 2)\n'
              'conf <- irace:::sampleUniform(p, 60, digits = 2)\n'
              'writeLines(apply(conf[, p$names], 1, function(x) buildCommandLine(x, p$switches)))\n')
    out = subprocess.run(["Rscript", "-e", script], cwd=tmp_path, check=True, capture_output=True, text=True)
    lines = out.stdout.splitlines()
    assert len(lines) == 60
    for line in lines:
        parse_fsm(line, strict=True)


def test_worker_answers_minus_the_score_and_caches_it(tmp_path: Path) -> None:
    setup = Setup("aggregation", 40, 4)
    text = "--nstates 2 --s0 0 --rwm0 20 --n0 1 --n0x0 0 --c0x0 5 --p0x0 0.3 --s1 4 --att1 2.5 --n1 1 --n1x0 0 " \
           "--c1x0 3 --p1x0 2 --w1x0 5.25"
    calls = [["7", "1", str(seed), "aggregation", *text.split()] for seed in (11, 12, 11)]
    expected = [-run_job(SimJob(emit_fsm(parse_fsm(text, strict=True), with_id=False), "aggregation", seed,
                                40, 4)).score for seed in (11, 12, 11)]
    socket_path = tmp_path / "w.sock"
    worker = Worker(socket_path, Cache(tmp_path / "cache.jsonl"), setup, processes=2)
    try:
        env = {**os.environ, SOCKET_ENV: str(socket_path)}
        runner = [sys.executable, "-S", "-E", str(IRACE_DIR / "target_runner.py")]
        one = subprocess.run([*runner, *calls[0]], env=env, check=True, capture_output=True, text=True)
        assert float(one.stdout) == expected[0]
        batch = subprocess.run([*runner, "--batch"], input="".join(" ".join(c) + "\n" for c in calls), env=env,
                               check=True, capture_output=True, text=True)
        assert [float(x) for x in batch.stdout.split()] == expected
        assert (worker.computed, worker.cached) == (2, 2)
        bad = subprocess.run([*runner, "1", "1", "5", "aggregation", "--nstates", "5"], env=env, capture_output=True)
        assert bad.returncode == 1 and bad.stdout == b""
    finally:
        worker.close()
    again = Worker(tmp_path / "w2.sock", Cache(tmp_path / "cache.jsonl"), setup, processes=1)
    try:
        assert again.costs(calls) == expected and again.computed == 0
    finally:
        again.close()


@needs_irace
def test_tiny_irace_run_and_its_replay_from_the_cache(tmp_path: Path) -> None:
    out = tmp_path / "run"
    options = {"nbIterations": 2}  # irace's defaults need >= 1008 runs for this grammar
    result = run_irace("aggregation", 130, 5, out, steps=30, robots=4, irace_options=options)
    assert 0 < result["runs_used"] <= 130
    assert result["sim_runs_computed"] + result["sim_runs_from_cache"] == result["runs_used"]
    assert len(result["trajectory"]) == 2 and result["trajectory"][-1]["runs"] == result["runs_used"]
    for row in result["trajectory"] + result["final_elites"]:
        assert emit_fsm(parse_fsm(row["elite"], strict=True), with_id=False) == row["elite"]
        assert 0 <= row["irace_mean"] <= 1
    assert result["final_elites"][0]["elite"] == result["trajectory"][-1]["elite"]
    assert trajectory(out) == [(row["runs"], row["elite"]) for row in result["trajectory"]]
    assert run_irace("aggregation", 130, 5, out, steps=30, robots=4, irace_options=options) == result  # done
    (out / "result.json").unlink()  # irace again, same seed: it replays the same runs, all from the cache
    replay = run_irace("aggregation", 130, 5, out, steps=30, robots=4, irace_options=options)
    assert replay["sim_runs_computed"] == 0 and replay["sim_runs_from_cache"] == result["runs_used"]
    assert (replay["trajectory"], replay["final_elites"]) == (result["trajectory"], result["final_elites"])


@pytest.mark.slow
@needs_irace
def test_killed_irace_resumes_without_recomputing(tmp_path: Path) -> None:
    """SIGKILL a run mid-way, rerun it: same result as an unbroken run, only the missing runs simulated."""
    args = ["--mission", "aggregation", "--budget", "1008", "--seed", "2", "--steps", "60", "--robots", "6"]
    script = str(IRACE_DIR / "run_irace.py")
    whole = tmp_path / "whole"
    subprocess.run([sys.executable, script, *args, "--out", str(whole)], check=True, capture_output=True)
    broken = tmp_path / "broken"
    proc = subprocess.Popen([sys.executable, script, *args, "--out", str(broken)], start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    cache = broken / "cache.jsonl"
    while not cache.exists() or len(cache.read_text().splitlines()) < 400:
        assert proc.poll() is None
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done_before = len(cache.read_text().splitlines())
    subprocess.run([sys.executable, script, *args, "--out", str(broken)], check=True, capture_output=True)
    a, b = (json.loads((d / "result.json").read_text()) for d in (whole, broken))
    assert (a["trajectory"], a["final_elites"]) == (b["trajectory"], b["final_elites"])
    assert b["sim_runs_computed"] == a["sim_runs_computed"] - done_before
