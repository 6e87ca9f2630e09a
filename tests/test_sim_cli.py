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
