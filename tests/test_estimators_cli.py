"""`pfsm estimate`: tables, JSON, targets starting with --, state removals, one-line errors with exit code 2."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from estimators._synthetic import simulate_synthetic
from optimizer.cli import main
from sim.fsm import parse_fsm

DATA = Path(__file__).parent / "data"
ARGOS = str(DATA / "argos_455_seed1_objlog.txt.gz")
B = "--nstates 2 --s0 1 --n0 1 --n0x0 0 --c0x0 5 --p0x0 0.5 --s1 1 --n1 1 --n1x0 0 --c1x0 5 --p1x0 0.5"
PI = B.replace("--p0x0 0.5", "--p0x0 0.3")


def run(capsys, *args: str) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as info:
        main(list(args))
    out = capsys.readouterr()
    return info.value.code, out.out, out.err


@pytest.fixture(scope="module")
def npz(tmp_path_factory) -> str:
    path = tmp_path_factory.mktemp("traces") / "runs.npz"
    simulate_synthetic(parse_fsm(B), runs=4, robots=3, steps=80, seed=1).save(path)
    return str(path)


def test_table_with_a_target_starting_with_dashes(capsys, npz):
    code, out, _ = run(capsys, "estimate", "--traces", npz, "--target", PI, "--estimator", "naive",
                       "--estimator", "dwis", "--estimator", "cwpdis")
    assert code == 0
    assert "naive" in out and "dwis" in out and "cwpdis" in out and "target 1" in out
    assert PI in out.replace("\n", " ") or "--p0x0 0.3" in out


def test_json_output(capsys, npz):
    code, out, _ = run(capsys, "estimate", "--traces", npz, "--target", PI, "--target", B, "--remove-state",
                       "1", "-e", "pdis", "-e", "ois", "--ci", "--n-boot", "20", "--json", "-O", "window=10")
    assert code == 0
    data = json.loads(out)
    assert data["runs"] == 4 and data["robots"] == 3 and data["steps"] == 80
    assert [t["label"] for t in data["targets"]] == ["target 1", "target 2", "remove state 1"]
    identity = data["targets"][1]["predictions"]
    assert identity["ois"]["value"] == pytest.approx(data["mean_score"])
    assert identity["pdis"]["value"] == pytest.approx(data["mean_score"])
    lo, hi = data["targets"][0]["predictions"]["pdis"]["interval"]
    assert lo <= hi
    assert data["options"] == {"window": 10}


def test_argos_history_and_targets_file(capsys, tmp_path):
    lines = [line for line in (DATA / "chocolate_foraging_variants.txt").read_text().splitlines()
             if line.startswith("--fsm-config 455")]
    targets = tmp_path / "targets.txt"
    targets.write_text("# variants of 455\n" + "\n".join(lines) + "\n")
    code, out, _ = run(capsys, "estimate", "--traces", ARGOS, "--targets-file", str(targets), "-e", "dwis",
                       "--json")
    assert code == 0
    data = json.loads(out)
    assert data["mean_score"] == 47.0 and len(data["targets"]) == len(lines)
    assert data["targets"][0]["label"] == lines[0].split()[1]


def test_list(capsys):
    code, out, _ = run(capsys, "estimate", "--list", "--json")
    assert code == 0
    assert {d["name"] for d in json.loads(out)} >= {"naive", "dwis", "ire", "cwpdis"}


@pytest.mark.parametrize("args, message", [
    (["-e", "nope"], "unknown"),
    (["-O", "gamma=0.5", "-e", "pdis"], "none of the estimators pdis takes it"),
    (["-O", "gamma"], "KEY=VALUE"),
    (["-O", "gamma=5", "--target", B], "gamma=5"),
    (["--target", "--nstates 1 --s0 1"], "give state removals with --remove-state"),
    (["--target", "--nstates 2 --s0 9"], "target 1: --s0"),
    ([], "no target"),
])
def test_errors_are_one_line_with_exit_code_2(capsys, npz, args, message):
    code, out, err = run(capsys, "estimate", "--traces", npz, *args)
    assert code == 2 and out == ""
    assert message in err and "Traceback" not in err
    assert len(err.strip().splitlines()) <= 2  # one message (rich may wrap it once)


def test_missing_or_bad_traces(capsys, tmp_path):
    code, _, err = run(capsys, "estimate", "--target", B)
    assert code == 2 and "missing --traces" in err
    code, _, err = run(capsys, "estimate", "--traces", str(tmp_path / "none.npz"), "--target", B)
    assert code == 2 and "no such file" in err
    code, _, err = run(capsys, "estimate", "--traces", str(DATA / "argos_fsmlog_header_455.txt"), "--remove-state",
                       "1")
    assert code == 2 and "truncated" in err
    code, out, _ = run(capsys, "estimate", "--traces", str(DATA / "argos_fsmlog_header_455.txt"), "--remove-state",
                       "1", "--allow-partial", "-e", "ois", "--json")
    assert code == 0 and json.loads(out)["steps"] == 2
