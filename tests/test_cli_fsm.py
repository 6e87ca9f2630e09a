"""`pfsm fsm check`: exit codes, one-line errors, tables and JSON; the installed console script."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from optimizer.cli import main

DATA = Path(__file__).parent / "data"
GOOD = "--nstates 2 --s0 0 --rwm0 5 --n0 1 --n0x0 0 --c0x0 3 --p0x0 2 --w0x0 4.5 --s1 1 --n1 1 --n1x0 0 " \
       "--c1x0 5 --p1x0 0.25"


def run(capsys, *args: str) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as info:
        main(list(args))
    out = capsys.readouterr()
    return info.value.code, out.out, out.err


def test_good_fsm_prints_a_table(capsys):
    code, out, _ = run(capsys, "fsm", "check", GOOD)
    assert code == 0
    assert "exploration" in out and "neighbours" in out and "fixed" in out
    assert GOOD in out


def test_json_output(capsys):
    code, out, _ = run(capsys, "fsm", "check", "--json", GOOD)
    assert code == 0
    data = json.loads(out)
    assert data["fsm"] == GOOD
    assert data["states"][0]["transitions"][0] == {"target": 1, "condition": "neighbours_count",
                                                   "condition_code": 3, "p": 2.0, "w": 4.5}


def test_file_of_reference_fsms(capsys):
    code, out, _ = run(capsys, "fsm", "check", "--json", "--file", str(DATA / "chocolate_foraging_elites.txt"))
    assert code == 0
    assert [d["id"] for d in json.loads(out)] == ["455", "947", "1383", "1225", "1424", "1313", "1256", "615"]


@pytest.mark.parametrize("args, message", [
    (["fsm", "check", "--nstates 2 --s0 7"], "--s0: behaviour of state 0 is 7, allowed range 0..5"),
    (["fsm", "check", ""], "empty FSM string"),
    (["fsm", "check"], "give exactly one of TEXT or --file"),
    (["fsm", "check", "--file", "/nonexistent/fsms.txt"], "/nonexistent/fsms.txt: cannot read"),
    (["fsm", "check", "--strict", "--file", str(DATA / "chocolate_foraging_elites.txt")],
     "chocolate_foraging_elites.txt:1: --nstates: number of states is 5, allowed range 1..4"),
])
def test_bad_input_one_line_exit_2(capsys, args, message):
    code, out, err = run(capsys, *args)
    assert code == 2
    assert out == ""
    assert err.count("\n") == 1 and message in err


def test_console_script_exit_codes(tmp_path):
    exe = shutil.which("pfsm", path=str(Path(sys.executable).parent))
    assert exe is not None, "the pfsm console script is not installed beside this Python"
    ok = subprocess.run([exe, "fsm", "check", GOOD], capture_output=True, text=True)
    assert ok.returncode == 0
    bad = subprocess.run([exe, "fsm", "check", "--nstates 1 --s0 0"], capture_output=True, text=True)
    assert bad.returncode == 2
    assert bad.stderr.strip() == "error: --rwm0: missing flag"
    assert "Traceback" not in bad.stderr
