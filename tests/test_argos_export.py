"""`pfsm export argos` / `sim.argos`: the .argos file parses and matches pfsm's missions, read back from the XML."""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import typer

from optimizer.cli import app, main
from sim import argos as A
from sim.engine import DEFAULT_ROBOTS, DEFAULT_STEPS, PLACEMENT_RADIUS, WHEEL_NOISE
from sim.errors import MissionError
from sim.missions import get_mission, mission_names
from sim.physics import CONTROL_STEP, SOLVER_ITERATIONS, SUBSTEPS
from sim.sensors import NOISE, RAB_LOSS, RAB_RANGE, ROBOT_RADIUS


def parse(text: str) -> ET.Element:
    root = ET.fromstring(text)
    assert root.tag == "argos-configuration"
    return root


def floats(text: str) -> list[float]:
    return [float(v) for v in text.split(",")]


def automode_id(name: str) -> int:
    """AutoMoDeController::Init: atoi(GetId().substr(5, 6).c_str()), i.e. the leading digits of name[5:11]."""
    digits = re.match(r"[+-]?\d*", name[5:11]).group()
    return int(digits) if digits.strip("+-") else 0


def box_corners(box: ET.Element) -> tuple[np.ndarray, float]:
    """The four floor corners of an ARGoS <box> (size x, y along the local axes, turned by the yaw) and its height."""
    sx, sy, sz = floats(box.get("size"))
    body = box.find("body")
    x, y, z = floats(body.get("position"))
    yaw, pitch, roll = floats(body.get("orientation"))
    assert z == 0 and pitch == 0 and roll == 0 and box.get("movable") == "false"
    c, s = math.cos(math.radians(yaw)), math.sin(math.radians(yaw))
    local = [(-sx / 2, -sy / 2), (sx / 2, -sy / 2), (sx / 2, sy / 2), (-sx / 2, sy / 2)]
    return np.array([(x + c * u - s * v, y + s * u + c * v) for u, v in local]), sz


def same_rectangles(boxes: list[ET.Element], walls, tolerance: float = 1e-6) -> None:
    """Every box is one wall (same four corners within `tolerance`, in any order, and same height), one to one."""
    assert len(boxes) == len(walls)
    remaining = list(walls)
    for box in boxes:
        corners, height = box_corners(box)
        key = np.array(sorted(map(tuple, corners)))
        match = [w for w in remaining
                 if np.abs(np.array(sorted(map(tuple, np.array(w.corners())))) - key).max() <= tolerance]
        assert len(match) == 1, f"box {box.get('id')} matches no wall"
        assert height == pytest.approx(match[0].height)
        remaining.remove(match[0])


@pytest.mark.parametrize("name", mission_names())
def test_walls_are_the_missions(name):
    arena = get_mission(name).arena
    text = A.argos_experiment(name)
    boxes = parse(text).find("arena").findall("box")
    boundary = [w for w in arena.walls if w.boundary]
    mm = 1e-3  # demiurge's dodecagon is written to the millimetre (.615, 1.066)
    if A.loop_functions(name).builds_interior_walls:  # the shelter: its loop functions add the other 3
        same_rectangles(boxes, boundary, mm)
        assert len(arena.walls) - len(boundary) == 3
        assert "3 walls of the mission are built by chocolate_sca_loop_functions" in text
    else:
        same_rectangles(boxes, arena.walls, mm)
    same_rectangles(parse(A.argos_experiment(name, all_walls=True)).find("arena").findall("box"), arena.walls, mm)
    assert len({b.get("id") for b in boxes}) == len(boxes)


def test_dodecagon_in_demiurges_convention():
    """As demiurge's files: size (0.01, 0.66, 0.08), the yaw is the direction of the wall's normal (mod 180, to
    the 0.02 degrees that the millimetre-rounded centres allow)."""
    root = parse(A.argos_experiment("foraging"))
    for box in root.find("arena").findall("box"):
        thickness, length, height = floats(box.get("size"))
        assert (thickness, length) == pytest.approx((0.01, 0.66))
        x, y, _ = floats(box.find("body").get("position"))
        yaw = floats(box.find("body").get("orientation"))[0]
        assert -90 < yaw <= 90
        assert (yaw - math.degrees(math.atan2(y, x))) % 180 == pytest.approx(0, abs=0.05) or \
            (yaw - math.degrees(math.atan2(y, x))) % 180 == pytest.approx(180, abs=0.05)


@pytest.mark.parametrize("name", mission_names())
def test_light_and_arena_size(name):
    arena = get_mission(name).arena
    space = parse(A.argos_experiment(name)).find("arena")
    lights = space.findall("light")
    assert len(lights) == 1
    position, intensity = floats(lights[0].get("position")), float(lights[0].get("intensity"))
    if arena.light is None:
        assert intensity == 0.0  # ARGoS's light sensor needs a light; intensity 0 reads nothing
    else:
        assert position == pytest.approx(list(arena.light.position))
        assert intensity == arena.light.intensity
    assert lights[0].get("medium") == "leds"
    size, center = floats(space.get("size")), floats(space.get("center"))
    assert center == [0, 0, 0]
    half = np.array(size) / 2
    points = [c for w in arena.walls for c in w.corners()]
    points += [tuple(floats(e.find("body").get("position"))[:2]) for e in space.findall("e-puck")]
    assert np.all(np.abs(np.array(points)) + ROBOT_RADIUS <= half[:2])
    assert np.all(np.abs(position[:2]) <= half[:2]) and 0 <= position[2] < size[2]
    assert all(w.height < size[2] for w in arena.walls)
    assert space.find("floor").get("source") == "loop_functions"


@pytest.mark.parametrize("robots", [DEFAULT_ROBOTS, 1, 9, 99, 100, A.MAX_ARGOS_ROBOTS])
def test_robot_ids_decode_to_1_to_n(robots):
    root = parse(A.argos_experiment("aggregation", robots=robots))
    epucks = root.find("arena").findall("e-puck")
    names = [e.get("id") for e in epucks]
    assert all(n.startswith("epuck") for n in names)
    assert sorted(automode_id(n) for n in names) == list(range(1, robots + 1))
    assert sorted(names) == names  # ARGoS's id-sorted map visits them in id order
    controller = root.find("controllers").find("automode_controller")
    assert all(e.find("controller").get("config") == controller.get("id") for e in epucks)
    params = root.find("loop_functions").find("params")
    assert int(params.get("number_robots")) == robots
    assert float(params.get("dist_radius")) == PLACEMENT_RADIUS
    xy = np.array([floats(e.find("body").get("position"))[:2] for e in epucks])
    assert xy.tolist() == [[0.0, -0.4]] + [[0.4, -0.6]] * (robots - 1)  # demiurge's placeholders


# demiurge's scenario files, e.g. experiments-loop-functions scenarios/vanilla/FSM/foraging.argos, copied verbatim
DEMIURGE_WALLS = """
-1.231,0,0 0,0,0|1.231,0,0 0,0,0|0,1.231,0 90,0,0|0,-1.231,0 90,0,0|-.615,-1.066,0 60,0,0|-1.066,-.615,0 30,0,0|
.615,1.066,0 60,0,0|1.066,.615,0 30,0,0|-.615,1.066,0 -60,0,0|-1.066,.615,0 -30,0,0|.615,-1.066,0 -60,0,0|
1.066,-.615,0 -30,0,0"""


@pytest.mark.parametrize("name", mission_names())
def test_walls_and_poses_are_demiurges(name):
    """As demiurge writes them, so ARGoS builds the same world and a seed gives demiurge's score: the 12 walls'
    text (size, position, yaw, in order) and the placeholders (robot 1 at (0, -0.4), the rest at (0.4, -0.6))."""
    space = parse(A.argos_experiment(name)).find("arena")
    boxes = space.findall("box")[:12]
    assert [b.get("size") for b in boxes] == ["0.01,.66,0.08"] * 12
    written = [f"{b.find('body').get('position')} {b.find('body').get('orientation')}" for b in boxes]
    assert written == [w.strip() for w in DEMIURGE_WALLS.replace("\n", "").split("|")]
    poses = [(e.find("body").get("position"), e.find("body").get("orientation")) for e in space.findall("e-puck")]
    assert poses == [("0,-0.4,0", "0,0,0")] + [("0.4,-0.6,0", "0,0,0")] * 19


def test_placeholders_move_off_a_wall():
    """A mission whose wall covers demiurge's placeholder points gets a ring outside every wall instead."""
    from sim.missions.base import Wall, box_wall, dodecagon_walls

    walls = dodecagon_walls() + (box_wall(0.3, 0.5, -0.7, -0.5, 0.1),)
    points = A.placeholders(walls, 20)
    reach = max(math.hypot(x, y) for w in walls for x, y in w.corners())
    assert min(math.hypot(x, y) for x, y in points) - ROBOT_RADIUS > reach
    assert A.placeholders(dodecagon_walls(), 3) == [(0.0, -0.4), (0.4, -0.6), (0.4, -0.6)]
    assert isinstance(walls[-1], Wall)


def test_the_demiurge_name_rule():
    """The rule the names must satisfy: demiurge's `epuck01_30` is id 1; `epuck_01_30` would be id 0."""
    assert automode_id("epuck01_30") == 1 and automode_id("epuck20_53") == 20
    assert automode_id("epuck_01_30") == 0
    assert A.robot_names(3) == ["epuck01_01", "epuck02_02", "epuck03_03"]


def test_length_is_250_s_at_10_ticks():
    experiment = parse(A.argos_experiment("foraging")).find("framework").find("experiment")
    ticks = int(experiment.get("ticks_per_second"))
    assert ticks * CONTROL_STEP == pytest.approx(1.0) and ticks == 10
    assert float(experiment.get("length")) == pytest.approx(DEFAULT_STEPS * CONTROL_STEP) == pytest.approx(250.0)
    for steps in (1, 7, 1234, 99_999):
        experiment = parse(A.argos_experiment("foraging", steps=steps)).find("framework").find("experiment")
        # ARGoS: m_unMaxSimulationClock = fExpLength * unTicksPerSec, truncated to an integer
        assert int(float(experiment.get("length")) * ticks) == steps
    assert all(int(float(repr(s / ticks)) * ticks) == s for s in range(1, 200_001))


@pytest.mark.parametrize("name", mission_names())
def test_sensors_actuators_and_loop_functions(name):
    root = parse(A.argos_experiment(name, seed=7, loop_functions_dir="/opt/elf/build/loop-functions/",
                                    controller_library="/opt/am/libautomode.so"))
    assert root.find("framework").find("experiment").get("random_seed") == "7"
    loop = root.find("loop_functions")
    assert loop.get("label") == A.loop_functions(name).label
    assert loop.get("library") == "/opt/elf/build/loop-functions/" + A.loop_functions(name).library
    assert {n: (A.loop_functions(n).label, A.loop_functions(n).library) for n in mission_names()} == {
        "aggregation": ("aggregation_loop_functions", "vanilla/libaggregation_loopfunc.so"),
        "foraging": ("foraging_loop_functions", "vanilla/libforaging_loopfunc.so"),
        "shelter": ("chocolate_sca_loop_functions", "chocolate/SCA/libchocolate_sca_loopfunc.so"),
        **{m: (f"chocolate_{m}_loop_functions", f"chocolate/{m.upper()}/libchocolate_{m}_loopfunc.so")
           for m in ("aac", "cfa", "lcn", "spc")}}
    controller = root.find("controllers").find("automode_controller")
    assert controller.get("library") == "/opt/am/libautomode.so"
    actuators, sensors = controller.find("actuators"), controller.find("sensors")
    assert float(actuators.find("epuck_wheels").get("noise_std_dev")) == WHEEL_NOISE
    assert actuators.find("epuck_rgb_leds") is not None
    rab_out, rab_in = actuators.find("epuck_range_and_bearing"), sensors.find("epuck_range_and_bearing")
    assert float(rab_out.get("range")) == RAB_RANGE
    assert float(rab_in.get("loss_probability")) == RAB_LOSS
    assert rab_in.get("noise_std_dev") is None  # pfsm has no range noise (argos3-epuck's default is 0)
    assert rab_out.get("medium") == rab_in.get("medium") == "rab"
    for sensor in ("epuck_proximity", "epuck_light", "epuck_ground"):
        assert float(sensors.find(sensor).get("noise_level")) == NOISE
    assert sensors.find("epuck_omnidirectional_camera") is not None
    assert controller.find("params") is not None  # ARGoS needs the node; the FSM comes from the command line
    media = {m.get("id") for m in root.find("media")}
    assert {"rab", "leds"} <= media
    dyn = root.find("physics_engines").find("dynamics2d")
    assert int(dyn.get("iterations")) == SUBSTEPS == SOLVER_ITERATIONS


def test_defaults():
    root = parse(A.argos_experiment("foraging"))
    assert root.find("framework").find("experiment").get("random_seed") == str(A.DEFAULT_SEED) != "0"
    assert root.find("loop_functions").get("library") == \
        "experiments-loop-functions/build/loop-functions/vanilla/libforaging_loopfunc.so"
    assert root.find("controllers").find("automode_controller").get("library") == A.DEFAULT_CONTROLLER_LIBRARY
    assert len(root.find("arena").findall("e-puck")) == DEFAULT_ROBOTS


@pytest.mark.parametrize("kwargs", [dict(robots=0), dict(robots=A.MAX_ARGOS_ROBOTS + 1), dict(steps=0),
                                    dict(seed=-1), dict(seed=2 ** 32), dict(loop_functions_dir=""),
                                    dict(controller_library=" "), dict(robots=2.5)])
def test_bad_input(kwargs):
    with pytest.raises(MissionError):
        A.argos_experiment("foraging", **kwargs)
    with pytest.raises(MissionError, match="aac, aggregation, cfa, foraging, lcn, shelter, spc"):
        A.argos_experiment("forage")


# --- the command line -------------------------------------------------------------------------------------------

def run(capsys, *args: str) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as info:
        main(list(args))
    out = capsys.readouterr()
    return info.value.code, out.out, out.err


def test_cli_writes_a_file(tmp_path, capsys):
    path = tmp_path / "foraging.argos"
    code, out, err = run(capsys, "export", "argos", "--mission", "foraging", "-o", str(path), "--seed", "3")
    assert code == 0 and out == "" and str(path) in err
    assert path.read_text() == A.argos_experiment("foraging", seed=3)
    parse(path.read_text())


def test_cli_stdout_and_options(capsys):
    code, out, _ = run(capsys, "export", "argos", "-m", "shelter", "--robots", "5", "--steps", "1200",
                       "--loop-functions-dir", "lf", "--controller-library", "am.so", "--all-walls")
    assert code == 0
    assert out == A.argos_experiment("shelter", robots=5, steps=1200, loop_functions_dir="lf",
                                     controller_library="am.so", all_walls=True)
    assert len(parse(out).find("arena").findall("box")) == 15


@pytest.mark.parametrize("args", [("-m", "forage"), ("-m", "foraging", "--robots", "0"),
                                  ("-m", "foraging", "--seed", "-2"), ("-m", "foraging", "--robots", "many")])
def test_cli_rejects_bad_input(capsys, args):
    code, out, err = run(capsys, "export", "argos", *args)
    assert code == 2 and out == ""
    if args[1] == "forage":
        assert err.strip().count("\n") == 0 and "unknown mission 'forage'" in err


def test_cli_unwritable_file(tmp_path, capsys):
    code, _, err = run(capsys, "export", "argos", "-m", "foraging", "-o", str(tmp_path / "no" / "f.argos"))
    assert code == 2 and "cannot write" in err


def test_cli_help_names_the_real_defaults():
    """The option defaults are resolved in sim.argos (to keep pymunk out of `pfsm --help`); the help must say them."""
    command = typer.main.get_command(app).commands["export"].commands["argos"]
    helps = {p.name: p.help or "" for p in command.params}
    assert f"{DEFAULT_STEPS} = {DEFAULT_STEPS * CONTROL_STEP:g} s" in helps["steps"]
    assert f"DEFAULT_ROBOTS: {DEFAULT_ROBOTS})" in helps["robots"]
    assert f"(default: {A.DEFAULT_SEED})" in helps["seed"]
    assert f"(default: {A.DEFAULT_LOOP_FUNCTIONS_DIR})" in helps["loop_functions_dir"]
    assert f"(default: {A.DEFAULT_CONTROLLER_LIBRARY})" in helps["controller_library"]


def test_sca_loop_functions_build_the_shelter_walls():
    """ChocolateSCALoopFunction::Init (experiments-loop-functions, chocolate/SCA), transcribed: the three boxes it
    adds are pfsm's shelter walls, so the exporter can leave them to it."""
    width, height, thick, y0 = 0.6, 0.15, 0.05, 0.0  # m_fWidthShelter, m_fHeightShelter, wall 0.05, shelter y

    def box(x, y, yaw_deg, sx, sy):
        c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
        local = [(-sx / 2, -sy / 2), (sx / 2, -sy / 2), (sx / 2, sy / 2), (-sx / 2, sy / 2)]
        return sorted((round(x + c * u - s * v, 6), round(y + s * u + c * v, 6)) for u, v in local)

    built = [box(0, y0 - height / 2 - thick / 2, 90, thick, width + thick),
             box(-width / 2 - thick / 4, y0 - thick / 2, 0, thick, height + thick),
             box(width / 2 + thick / 4, y0 - thick / 2, 0, thick, height + thick)]
    interior = [w for w in get_mission("shelter").arena.walls if not w.boundary]
    assert sorted(built) == sorted(sorted(map(tuple, np.round(np.array(w.corners()), 6))) for w in interior)
    assert all(w.height == pytest.approx(0.2) for w in interior)  # CVector3(..., 0.2) in the loop functions


def test_the_automode_command_line_reads_back_as_the_fsm():
    from sim.argos import automode_command
    from sim.fsm import parse_fsm

    fsm = parse_fsm("--fsm-config 947 --nstates 2 --s0 0 --rwm0 5 --n0 1 --n0x0 0 --c0x0 5 --p0x0 0.25 --s1 1")
    line = automode_command(fsm, "shelter", seed=7)
    assert line.startswith("automode_main -n -c shelter.argos --seed 7 --fsm-config --nstates 2 ")
    assert "947" not in line  # automode_main reads no irace label
    assert parse_fsm(line).states == fsm.states


def test_cli_cfa_warns_about_the_upstream_bug(capsys):
    code, out, err = run(capsys, "export", "argos", "-m", "cfa")
    assert code == 0 and parse(out).find("loop_functions").get("label") == "chocolate_cfa_loop_functions"
    assert "warning:" in err and "fTotalDistance +=" in err
    code, _, err = run(capsys, "export", "argos", "-m", "lcn")
    assert code == 0 and "warning" not in err


@pytest.mark.parametrize("name, seconds", [("aac", 120), ("cfa", 120), ("lcn", 120), ("spc", 120), ("foraging", 250)])
def test_the_missions_own_length(name, seconds):
    experiment = parse(A.argos_experiment(name)).find("framework").find("experiment")
    assert float(experiment.get("length")) == seconds
