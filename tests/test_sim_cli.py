"""`pfsm simulate`: FSM strings starting with "--", JSON output, traces file, one-line errors."""

from __future__ import annotations

import json

import pytest

from optimizer.cli import main
from sim.trace import TraceSet

WALK = "--nstates 1 --s0 0 --rwm0 50"


def run(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    out = capsys.readouterr()
    return exc.value.code, out.out, out.err


def test_simulate_json_and_traces(tmp_path, capsys):
    path = tmp_path / "runs.npz"
    code, out, _ = run(["simulate", "--mission", "aggregation", "--fsm", WALK, "--runs", "3", "--steps", "30",
                        "--robots", "6", "--seed", "4", "-j", "2", "--json", "--out", str(path)], capsys)
    assert code == 0
    data = json.loads(out)
    assert data["fsm"] == WALK and data["mission"] == "aggregation" and len(data["scores"]) == 3
    assert data["argos_command"] == f"automode_main -n -c aggregation.argos --seed 1 --fsm-config {WALK}"
    traces = TraceSet.load(path, fsm=WALK, mission="aggregation")
    assert traces.runs == 3 and traces.robots == 6 and traces.steps == 30
    assert list(traces.scores) == data["scores"] and list(traces.seeds) == data["seeds"]


def test_simulate_table_and_fsm_file(tmp_path, capsys):
    f = tmp_path / "fsm.txt"
    f.write_text(f"\n{WALK}\n")
    code, out, _ = run(["simulate", "-m", "shelter", "--fsm-file", str(f), "--runs", "2", "--steps", "20"], capsys)
    assert code == 0 and "mean" in out and "std" in out


@pytest.mark.parametrize("argv, message", [
    (["--mission", "nowhere", "--fsm", WALK], "unknown mission"),
    (["--mission", "foraging", "--fsm", "--nstates 1 --s0 9"], "--s0"),
    (["--mission", "foraging"], "exactly one of"),
    (["--mission", "foraging", "--fsm", WALK, "--runs", "0"], "--runs"),
])
def test_simulate_bad_input(argv, message, capsys):
    code, out, err = run(["simulate", *argv, "--steps", "5"], capsys)
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1


FILE_FSMS = ("# a comment, then a blank line\n\n"
             "--fsm-config walk --nstates 1 --s0 0 --rwm0 50\n"
             "--nstates 1 --s0 9\n"
             "--fsm-config two --nstates 2 --s0 0 --rwm0 5 --n0 1 --n0x0 0 --c0x0 5 --p0x0 0.25 --s1 1\n")
ARGS = ["-m", "aggregation", "--runs", "3", "--steps", "30", "--robots", "6", "--seed", "5"]


def test_simulate_a_file_of_fsms_on_common_seeds(tmp_path, capsys):
    f = tmp_path / "fsms.txt"
    f.write_text(FILE_FSMS)
    code, out, err = run(["simulate", "--fsm-file", str(f), *ARGS, "--json"], capsys)
    assert code == 2  # the bad line is reported, the others still ran
    assert f"{f}:4: --s0: behaviour of state 0 is 9" in err
    data = json.loads(out)
    assert [(r["line"], r["id"]) for r in data["fsms"]] == [(3, "walk"), (5, "two")]
    assert data["errors"] == [f"{f}:4: --s0: behaviour of state 0 is 9, allowed range 0..5"]
    for row in data["fsms"]:  # each row is what simulating that FSM alone on the same seeds gives
        code, single, _ = run(["simulate", "--fsm", row["fsm"], *ARGS, "--json"], capsys)
        alone = json.loads(single)
        assert code == 0 and alone["scores"] == row["scores"] and alone["seeds"] == data["seeds"]
        assert row["ci95"][0] <= row["mean"] <= row["ci95"][1]
    code, parallel, _ = run(["simulate", "--fsm-file", str(f), *ARGS, "--json", "-j", "2"], capsys)
    assert json.loads(parallel)["fsms"] == data["fsms"]
    code, table, err = run(["simulate", "--fsm-file", str(f), *ARGS], capsys)
    assert code == 2 and "walk" in table and "two" in table and "95% CI" in table and ":4:" in err


def test_simulate_a_file_on_a_dask_cluster(tmp_path, capsys):
    distributed = pytest.importorskip("distributed")
    f = tmp_path / "fsms.txt"
    f.write_text("\n".join(line for line in FILE_FSMS.splitlines() if "s0 9" not in line))
    code, serial, _ = run(["simulate", "--fsm-file", str(f), *ARGS, "--json"], capsys)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl:
        code_dask, dask_out, _ = run(["simulate", "--fsm-file", str(f), *ARGS, "--json", "--scheduler",
                                      cl.scheduler_address], capsys)
    assert code == code_dask == 0
    assert json.loads(dask_out)["fsms"] == json.loads(serial)["fsms"]


@pytest.mark.parametrize("extra, message", [
    (["--out", "x.npz"], "--out, --rrd, --spawn and --connect take one FSM"),
    (["--rrd", "x.rrd"], "take one FSM"),
])
def test_simulate_file_refuses_single_fsm_options(tmp_path, capsys, extra, message):
    f = tmp_path / "fsms.txt"
    f.write_text(FILE_FSMS)
    code, _, err = run(["simulate", "--fsm-file", str(f), *ARGS, *extra], capsys)
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1


def test_simulate_file_without_fsms(tmp_path, capsys):
    f = tmp_path / "empty.txt"
    f.write_text("# nothing\n\n")
    code, _, err = run(["simulate", "--fsm-file", str(f), *ARGS], capsys)
    assert code == 2 and "no FSM in the file" in err
