"""A mission defined outside the package (tests/user_missions, not part of pfsm) in every command, and the one-line
errors of a bad mission spec."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from optimizer.cli._common import MISSION_HELP
from sim.errors import MissionError
from sim.missions import MISSIONS, get_mission, mission_key, mission_names

HERE = Path(__file__).resolve().parent
SPEC = "corner_mission:Corner"
FSM = "--nstates 2 --s0 0 --rwm0 20 --n0 1 --n0x0 0 --c0x0 2 --p0x0 0.9 --s1 1"


@pytest.fixture
def user_dir(monkeypatch):
    """The user's module directory on the path, as for a user who runs pfsm beside their module."""
    monkeypatch.syspath_prepend(str(HERE / "user_missions"))
    return HERE / "user_missions"


def cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    """The pfsm command, run as a user runs it: a fresh process in the directory of their module."""
    env = {**os.environ, "PYTHONPATH": ""}
    return subprocess.run([sys.executable, "-m", "optimizer.cli", *args], capture_output=True, text=True, cwd=cwd,
                          env=env, timeout=600)


def test_registry_lists_the_seven_missions_and_the_help_says_them():
    assert mission_names() == ["aac", "aggregation", "cfa", "foraging", "lcn", "shelter", "spc"]
    assert MISSION_HELP.startswith(", ".join(mission_names()) + ", or module:ClassName")
    for name in mission_names():
        assert get_mission(name).name == name == mission_key(get_mission(name))
    assert {name: get_mission(name).default_steps for name in MISSIONS} == {
        "aac": 1200, "cfa": 1200, "lcn": 1200, "spc": 1200, "aggregation": 2500, "foraging": 2500, "shelter": 2500}


def test_a_user_mission_by_module_spec(user_dir):
    mission = get_mission(SPEC)
    assert mission.name == "corner" and mission.default_steps == 300
    assert mission_key(mission) == SPEC
    from sim import simulate

    run = simulate(FSM, SPEC, 3)
    assert run.objective.shape == (300,)
    assert run.score == simulate(FSM, mission, 3).score


@pytest.mark.parametrize("spec, message", [
    ("forage", "unknown mission 'forage'; valid missions: aac, aggregation, cfa"),
    ("no_such_module:Mission", "cannot import 'no_such_module': ModuleNotFoundError"),
    ("broken_module:Mission", "cannot import 'broken_module': RuntimeError: the user's module is broken"),
    ("corner_mission:Missing", "module 'corner_mission' has no 'Missing'"),
    ("corner_mission:NotAMission", "is not a subclass of sim.missions.Mission"),
    ("corner_mission:BadStep", "MissionRun.step(x, y) must return (o_t, credit of shape (robots,))"),
    ("corner_mission:", "expected module:ClassName"),
])
def test_bad_mission_specs_are_one_line(user_dir, spec, message):
    with pytest.raises(MissionError) as info:
        get_mission(spec)
    assert message in str(info.value) and "\n" not in str(info.value)


def test_a_class_in_main_has_no_key():
    from tests.user_missions.corner_mission import Corner

    Local = type("Local", (Corner,), {"__module__": "__main__"})
    with pytest.raises(MissionError, match="importable module"):
        mission_key(Local())


def test_simulate_search_and_export_run_a_user_mission(tmp_path):
    """The three commands from a user's directory, pfsm untouched: the spec resolves in the CLI and in the
    worker processes (two workers)."""
    work = tmp_path / "lab"
    work.mkdir()
    (work / "corner_mission.py").write_text((HERE / "user_missions" / "corner_mission.py").read_text())
    out = cli("simulate", "-m", SPEC, "--fsm", FSM, "-n", "3", "-j", "2", "--json", cwd=work)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert result["steps"] == 300 and len(result["scores"]) == 3
    out = cli("search", "-m", SPEC, "--budget", "24", "--runs", "3", "--population", "2", "--neighbours", "4",
              "--top-k", "2", "--test-runs", "2", "--workers", "2", "--out", str(work / "run"), "--json", cwd=work)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["mission"] == SPEC
    out = cli("export", "argos", "-m", SPEC, cwd=work)
    assert out.returncode == 0, out.stderr
    assert 'label="corner_loop_functions"' in out.stdout and 'length="30.0"' in out.stdout


def test_cli_bad_mission_module_is_one_line_and_exit_2(tmp_path):
    (tmp_path / "oops.py").write_text("import no_such_dependency\n")
    for command in (["simulate", "-m", "oops:M", "--fsm", FSM], ["search", "-m", "oops:M"],
                    ["export", "argos", "-m", "oops:M"]):
        out = cli(*command, cwd=tmp_path)
        assert out.returncode == 2, (command, out.stderr)
        assert out.stderr.strip().count("\n") == 0 and "cannot import 'oops'" in out.stderr


def test_an_installed_entry_point_is_a_mission_by_name(user_dir, monkeypatch):
    """A package that declares [project.entry-points."pfsm.missions"] corner = "corner_mission:Corner"."""
    import importlib.metadata

    import sim.missions as M

    point = importlib.metadata.EntryPoint(name="corner", value=SPEC, group=M.ENTRY_POINT_GROUP)
    monkeypatch.setattr(M, "_entry_points", lambda: [point])
    monkeypatch.setattr(M, "_LOADED", {})
    assert "corner" in mission_names()
    mission = get_mission("corner")
    assert mission.default_steps == 300 and mission_key(mission) == "corner"
