"""ARGoS3 experiment files (`.argos`) for AutoMoDe that reproduce a pfsm mission.

`argos_experiment(mission, ...)` returns the XML text of an experiment that `automode_main -c FILE
--fsm-config ...` (ARGoS3-AutoMoDe) runs with the demiurge loop functions of that mission. Every
number of the world comes from pfsm itself: the walls, the light and the placement radius from
`sim.missions.get_mission(name).arena` and `sim.engine`, the length from the mission's `default_steps`
and `sim.physics.CONTROL_STEP`, the noise and range-and-bearing settings from `sim.sensors` and
`sim.engine` (automode-semantics.md section 3). The floor colours and the score are not written
here: as in every demiurge scenario, the loop functions paint the floor (`<floor
source="loop_functions">`) and compute the objective; their geometry was checked against pfsm's.

What the file follows, and from where (public repositories, read for this module):

- demiurge-project/experiments-loop-functions (as in the fork rafftod/experiments-loop-functions):
  `scenarios/vanilla/EvoStick/foraging_nn.argos` and `scenarios/example/aggregation_*_chocolate.argos`
  (the layout of the whole file: framework, `<loop_functions>` with `<params dist_radius
  number_robots>`, the e-puck sensors and actuators with their noise, RaB `range` 0.7 and
  `loss_probability` 0.85, `<arena size="10, 10, 2">`, `<floor source="loop_functions"
  pixels_per_meter="300">`, the light, the 12 walls as `<box size="0.01,.66,0.08">` turned by their
  yaw, the e-pucks declared in the file, dynamics2d, the `leds`/`rab` media, an empty
  visualization); `loop-functions/vanilla/{Aggregation,Foraging}TwoSpotsLoopFunc.cpp` and
  `loop-functions/chocolate/SCA/ChocolateSCALoopFunc.cpp` with their `CMakeLists.txt` (the labels
  `aggregation_loop_functions`, `foraging_loop_functions`, `chocolate_sca_loop_functions`, the
  libraries `vanilla/libaggregation_loopfunc.so`, `vanilla/libforaging_loopfunc.so`,
  `chocolate/SCA/libchocolate_sca_loopfunc.so` under `build/loop-functions/`; the SCA loop
  functions build the shelter's three walls themselves in `Init()`, as boxes `wall_center`,
  `wall_left`, `wall_right` equal to pfsm's, so they are not written again by default);
  `src/CoreLoopFunctions.cpp` (`MoveRobots()`: the robots are declared in the XML and moved at
  `Init()`/`Reset()` to `GetRandomPosition()`, the a <= b disc rule of radius `dist_radius`, with
  a uniform heading, redrawn up to 1000 times on a collision). Robots are therefore not placed by a
  `<distribute>` block: their poses in the file are placeholders. They are demiurge's, robot 1 at
  (0, -0.4) and the others stacked at (0.4, -0.6): ARGoS rejects a draw that collides with a robot
  still waiting there, so only the same placeholders give the same per-seed scores as demiurge's
  scenario files (docs/missions.md). A mission whose walls cover them gets a ring outside the arena.
- ARGoS3-AutoMoDe (KenN7/argos3-AutoMoDe, p-baldini/ARGoS3-AutoMoDe): `src/core/AutoMoDeController.cpp`
  (the controller `automode_controller`; the robot id is `atoi(GetId().substr(5, 6))` and goes out
  as one byte of the RaB message, so the names are `epuck` + a zero-padded id 1..255 + `_` + the
  id again, as the demiurge names `epuck01_30`; the sensors and actuators it asks for),
  `src/SimLibrary.cmake` (the library `build/src/libautomode.so`), `src/AutoMoDeMain.cpp` (`-s/--seed`,
  `-r/--readable-fsm`, `--fsm-config` last), `optimization/target-runner` (`automode_main -n -c FILE
  --seed S --fsm-config ...`), `experiments/example/*.argos`.
- demiurge-project/argos3-epuck: the attributes of the e-puck plugins (`noise_std_dev` of the
  wheels: v += v N(0, s); `range` of the RaB actuator; `loss_probability` and `noise_std_dev` of
  the RaB sensor, the latter left at 0 since pfsm has no range noise; `noise_level` of the
  proximity, light and ground sensors).
- ilpincy/argos3 `src/core/simulator/simulator.cpp`: `length` is in seconds and the run stops after
  `length * ticks_per_second` ticks; `random_seed="0"` means a seed taken from the clock.
  `orientation="Z,Y,X"` is in degrees (yaw first).

The 12 walls of the dodecagon are written as demiurge's files write them, with the positions rounded
to the millimetre (.615, 1.066): ARGoS then builds the same arena, bit for bit, and the same seed
gives the same run. Other walls are written from pfsm's definition. Where the references and pfsm
differ in anything else (lights of older example files), pfsm's mission definition is written.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Sequence

from sim.engine import DEFAULT_ROBOTS, MAX_ROBOTS, PLACEMENT_RADIUS, WHEEL_NOISE
from sim.errors import MissionError
from sim.fsm import FSM, emit_fsm, parse_fsm
from sim.missions import Mission, get_mission
from sim.missions.base import Light, LoopFunctions, Wall, dodecagon_walls
from sim.physics import CONTROL_STEP, SUBSTEPS
from sim.sensors import NOISE, RAB_LOSS, RAB_RANGE, ROBOT_RADIUS

# Where a standard build of the two demiurge repositories puts the libraries, both cloned side by
# side in the directory automode_main is started from (ARGoS opens a relative library path from the
# working directory): experiments-loop-functions/build/loop-functions/<group>/lib*_loopfunc.so and
# ARGoS3-AutoMoDe/build/src/libautomode.so (neither repository has an install step for them).
DEFAULT_LOOP_FUNCTIONS_DIR = "experiments-loop-functions/build/loop-functions"
DEFAULT_CONTROLLER_LIBRARY = "ARGoS3-AutoMoDe/build/src/libautomode.so"
DEFAULT_SEED = 1  # ARGoS reads random_seed="0" as "take one from the clock": not reproducible
MAX_SEED = 2 ** 32 - 1  # random_seed is a UInt32
MAX_STEPS = 2 ** 32 - 1  # ARGoS counts the run's ticks in a UInt32
MAX_ARGOS_ROBOTS = min(MAX_ROBOTS, 255)  # AutoMoDe sends its id in one byte; id 0 means "no id"

CONTROLLER_ID = "automode"  # <automode_controller id=...>, referenced by every e-puck
ARGOS_ARENA_SIZE = (10.0, 10.0, 2.0)  # the ARGoS space (metres), centred on the origin, as demiurge's
FLOOR_PIXELS_PER_METER = 300  # resolution of the floor texture the loop functions paint
RAB_DATA_SIZE = 4  # bytes of an AutoMoDe RaB message (InitializeActuation fills 4)
# ARGoS's e-puck light sensor needs a light entity; a mission without a light gets one of
# intensity 0 (it adds nothing to any reading), placed as in demiurge's aggregation scenarios.
NO_LIGHT = Light((0.0, -ARGOS_ARENA_SIZE[1] / 2, 0.4), 0.0)

#: the dodecagon as demiurge's scenario files write it (e.g. scenarios/vanilla/FSM/foraging.argos): the box
#: centre as text, the yaw in degrees, in their order
DEMIURGE_DODECAGON: tuple[tuple[str, str, float], ...] = (
    ("-1.231", "0", 0.0), ("1.231", "0", 0.0), ("0", "1.231", 90.0), ("0", "-1.231", 90.0),
    ("-.615", "-1.066", 60.0), ("-1.066", "-.615", 30.0), (".615", "1.066", 60.0), ("1.066", ".615", 30.0),
    ("-.615", "1.066", -60.0), ("-1.066", ".615", -30.0), (".615", "-1.066", -60.0), ("1.066", "-.615", -30.0),
)
#: demiurge's placeholder poses: robot 1 here, every other robot stacked at the second point
DEMIURGE_PLACEHOLDERS = ((0.0, -0.4), (0.4, -0.6))


def loop_functions(mission: str | Mission) -> LoopFunctions:
    """The ARGoS loop functions of a mission; MissionError when it declares none."""
    mission = get_mission(mission)
    if mission.loop_functions is None:
        raise MissionError(f"mission {mission.name!r} names no ARGoS loop functions (Mission.loop_functions), "
                           f"so it cannot be exported")
    return mission.loop_functions


def ticks_per_second() -> int:
    """ARGoS ticks per second: one tick is one pfsm control step."""
    ticks = round(1.0 / CONTROL_STEP)
    if ticks < 1 or not math.isclose(ticks * CONTROL_STEP, 1.0, rel_tol=1e-9):
        raise ValueError(f"CONTROL_STEP {CONTROL_STEP} s is not 1/n s: ARGoS needs whole ticks per second")
    return ticks


def robot_names(robots: int) -> list[str]:
    """E-puck names whose AutoMoDe ids (`atoi(name.substr(5, 6))`) are 1..robots: `epuck01_01`, ...

    The id is zero-padded to the same width for all robots (two digits up to 99, three above), so
    that ARGoS's id-sorted entity map visits the robots in id order.
    """
    width = max(2, len(str(robots)))
    return [f"epuck{i:0{width}d}_{i:0{width}d}" for i in range(1, robots + 1)]


def wall_box(wall: Wall) -> tuple[tuple[float, float, float], tuple[float, float, float], float]:
    """A wall as an ARGoS `<box>`: (body position, size, yaw in degrees), in demiurge's convention.

    The size is (thickness, length, height), so the long side is the box's local y axis and the yaw
    is the wall's angle minus 90 degrees, reduced to (-90, 90] (a box is symmetric under a half turn).
    That writes the dodecagon exactly as demiurge's files do: x = +-1.231 at yaw 0, y = +-1.231 at 90.
    """
    yaw = math.degrees(wall.angle) - 90.0
    yaw = -((-yaw + 90.0) % 180.0) + 90.0  # into (-90, 90]
    return (wall.center[0], wall.center[1], 0.0), (wall.thickness, wall.length, wall.height), yaw


def _num(value: float) -> str:
    """A number for the XML: rounded to 1e-9 (a nanometre; cos(pi/2) is 0), no exponent at these sizes, no -0."""
    text = f"{round(value, 9):.12g}"
    return "0" if text in ("-0", "0") else text


def _vec(values: Iterable[float]) -> str:
    return ",".join(_num(v) for v in values)


def _comment(parent: ET.Element, text: str) -> None:
    if "--" in text or text.endswith("-"):
        raise ValueError(f"an XML comment cannot hold '--': {text!r}")
    parent.append(ET.Comment(f" {text} "))


def _sub(parent: ET.Element, tag: str, **attributes: str) -> ET.Element:
    return ET.SubElement(parent, tag, attributes)


def _boxes(walls: Sequence[Wall]) -> list[tuple[str, str, float]]:
    """(position, size, yaw) of each wall's `<box>`: demiurge's text for the dodecagon, pfsm's numbers otherwise."""
    boundary = [w for w in walls if w.boundary]
    rest = [w for w in walls if not w.boundary]
    if boundary == list(dodecagon_walls()):
        size = "0.01,.66,0.08"  # demiurge's text
        boxes = [(f"{x},{y},0", size, yaw) for x, y, yaw in DEMIURGE_DODECAGON]
    else:
        rest = list(walls)
        boxes = []
    for wall in rest:
        position, size3, yaw = wall_box(wall)
        boxes.append((_vec(position), _vec(size3), yaw))
    return boxes


def placeholders(walls: Sequence[Wall], robots: int) -> list[tuple[float, float]]:
    """Where the e-pucks wait to be placed: demiurge's two points when no wall covers them, else a ring
    outside the arena (which never blocks a draw)."""
    first, rest = DEMIURGE_PLACEHOLDERS
    clear = all(_clear_of(p, walls) for p in (first, rest))
    if clear:
        return [first] + [rest] * (robots - 1)
    ring = _placeholder_ring(walls, robots)
    return [(ring * math.cos(2.0 * math.pi * i / robots), ring * math.sin(2.0 * math.pi * i / robots))
            for i in range(robots)]


def _clear_of(point: tuple[float, float], walls: Sequence[Wall]) -> bool:
    """Whether a robot at `point` touches no wall (its disc is apart from each wall's rectangle)."""
    for wall in walls:
        c, s = math.cos(wall.angle), math.sin(wall.angle)
        dx, dy = point[0] - wall.center[0], point[1] - wall.center[1]
        u, v = abs(c * dx + s * dy) - wall.length / 2, abs(-s * dx + c * dy) - wall.thickness / 2
        if math.hypot(max(u, 0.0), max(v, 0.0)) < ROBOT_RADIUS:
            return False
    return True


def _placeholder_ring(walls: Sequence[Wall], robots: int) -> float:
    """Radius of the ring, outside every wall and inside the ARGoS space, where the e-pucks wait to be placed."""
    gap = 3.0 * ROBOT_RADIUS  # centre-to-centre spacing along the ring, and clearance from the walls
    outside = max((math.hypot(x, y) for w in walls for x, y in w.corners()), default=0.0) + 2.0 * ROBOT_RADIUS
    radius = max(outside, PLACEMENT_RADIUS + 2.0 * ROBOT_RADIUS, robots * gap / (2.0 * math.pi))
    if radius + ROBOT_RADIUS > min(ARGOS_ARENA_SIZE[:2]) / 2:
        raise MissionError(f"{robots} robots do not fit around the arena in the {_vec(ARGOS_ARENA_SIZE)} m ARGoS space")
    return radius


def _check_range(option: str, value: int, low: int, high: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise MissionError(f"{option} is {value!r}, allowed range {low}..{high}")


def argos_experiment(
    mission: str | Mission,
    *,
    steps: int | None = None,
    robots: int | None = None,
    seed: int = DEFAULT_SEED,
    loop_functions_dir: str = DEFAULT_LOOP_FUNCTIONS_DIR,
    controller_library: str = DEFAULT_CONTROLLER_LIBRARY,
    all_walls: bool = False,
) -> str:
    """The `.argos` XML of `mission` for AutoMoDe: `steps` control steps (default the mission's own),
    `robots` e-pucks (default `DEFAULT_ROBOTS`), ARGoS `random_seed` `seed` (0: from the clock).

    `loop_functions_dir` is the `loop-functions` folder of an experiments-loop-functions build and
    `controller_library` the path of `libautomode.so`; both are written as given (ARGoS resolves a
    relative path from the directory automode_main runs in). The walls the mission's loop
    functions build themselves (the shelter's) are left out, with a comment, unless `all_walls`
    (for loop functions that do not). Bad input raises `MissionError`.
    """
    mission = get_mission(mission)
    steps = mission.default_steps if steps is None else steps
    robots = DEFAULT_ROBOTS if robots is None else robots
    _check_range("steps", steps, 1, MAX_STEPS)
    _check_range("robots", robots, 1, MAX_ARGOS_ROBOTS)
    _check_range("seed", seed, 0, MAX_SEED)
    for option, path in (("loop_functions_dir", loop_functions_dir), ("controller_library", controller_library)):
        if not isinstance(path, str) or not path.strip():
            raise MissionError(f"{option} must be a non-empty path")
    loop = loop_functions(mission)
    arena = mission.arena
    ticks = ticks_per_second()
    length = steps / ticks  # repr of steps / ticks times ticks truncates back to steps (checked in the tests)

    root = ET.Element("argos-configuration")
    _comment(root, f"pfsm mission {mission.name!r}: {steps} control steps ({length:g} s at {ticks} ticks/s), "
                   f"{robots} e-pucks. Written by 'pfsm export argos'. Run with automode_main, e.g. "
                   f"automode_main -n -c THIS_FILE -s SEED followed by the fsm-config option and the FSM "
                   f"(it must come last).")

    # Framework
    framework = _sub(root, "framework")
    _sub(framework, "experiment", length=repr(length), ticks_per_second=str(ticks), random_seed=str(seed))

    # Loop functions: robot placement, floor, objective
    library = loop_functions_dir.rstrip("/") + "/" + loop.library
    loop_node = _sub(root, "loop_functions", library=library, label=loop.label)
    _sub(loop_node, "params", dist_radius=_num(PLACEMENT_RADIUS), number_robots=str(robots))

    # Controller: AutoMoDe on the e-puck, reference model 1.2
    controllers = _sub(root, "controllers")
    controller = _sub(controllers, "automode_controller", id=CONTROLLER_ID,
                      library=controller_library)
    actuators = _sub(controller, "actuators")
    _sub(actuators, "epuck_wheels", implementation="default", noise_std_dev=_num(WHEEL_NOISE))
    _sub(actuators, "epuck_rgb_leds", implementation="default", medium="leds")
    _sub(actuators, "epuck_range_and_bearing", implementation="medium", medium="rab",
         data_size=str(RAB_DATA_SIZE), range=_num(RAB_RANGE))
    sensors = _sub(controller, "sensors")
    _sub(sensors, "epuck_proximity", implementation="default", show_rays="false", noise_level=_num(NOISE),
         calibrated="true")
    _sub(sensors, "epuck_range_and_bearing", implementation="medium", medium="rab", data_size=str(RAB_DATA_SIZE),
         loss_probability=_num(RAB_LOSS), calibrated="true")
    _sub(sensors, "epuck_light", implementation="default", show_rays="false", noise_level=_num(NOISE),
         calibrated="true")
    _sub(sensors, "epuck_ground", implementation="rot_z_only", noise_level=_num(NOISE), calibrated="true")
    _sub(sensors, "epuck_omnidirectional_camera", implementation="rot_z_only", medium="leds", show_rays="false")
    _comment(controller, "the FSM comes from automode_main's command line")
    _sub(controller, "params")

    # Arena: floor from the loop functions, the light, the walls, the robots
    space = _sub(root, "arena", size=_vec(ARGOS_ARENA_SIZE), center="0,0,0")
    _sub(space, "floor", id="floor", source="loop_functions", pixels_per_meter=str(FLOOR_PIXELS_PER_METER))
    light = arena.light
    if light is None:
        _comment(space, "the mission has no light; the e-puck light sensor needs one: intensity 0")
        light = NO_LIGHT
    _sub(space, "light", id="light", position=_vec(light.position), orientation="0,0,0", color="yellow",
         intensity=_num(light.intensity), medium="leds")
    built = loop.builds_interior_walls and not all_walls
    written = [w for w in arena.walls if w.boundary or not built]
    for k, (position, size, yaw) in enumerate(_boxes(written), 1):
        box = _sub(space, "box", id=f"wall_{k}", size=size, movable="false")
        _sub(box, "body", position=position, orientation=_vec((yaw, 0.0, 0.0)))
    skipped = len(arena.walls) - len(written)
    if skipped:
        _comment(space, f"the other {skipped} walls of the mission are built by {loop.label} in Init(); "
                        f"pfsm export argos writes them here too with its all-walls option")
    _comment(space, f"placeholder poses: {loop.label} moves every e-puck into the disc of radius "
                    f"{_num(PLACEMENT_RADIUS)} m at the start of the run")
    for name, (x, y) in zip(robot_names(robots), placeholders(arena.walls, robots), strict=True):
        epuck = _sub(space, "e-puck", id=name)
        _sub(epuck, "body", position=_vec((x, y, 0.0)), orientation="0,0,0")
        _sub(epuck, "controller", config=CONTROLLER_ID)

    # Physics and media
    engines = _sub(root, "physics_engines")
    # ARGoS reads `iterations` as the physics sub-steps per tick (and dynamics2d also as Chipmunk's
    # solver iterations); pfsm's SUBSTEPS and SOLVER_ITERATIONS are both ARGoS's default, 10.
    _sub(engines, "dynamics2d", id="dyn2d", iterations=str(SUBSTEPS))
    media = _sub(root, "media")
    _sub(media, "led", id="leds", grid_size="1,1,1")
    _sub(media, "range_and_bearing", id="rab")
    _sub(root, "visualization")

    ET.indent(root, space="  ")
    return '<?xml version="1.0" ?>\n' + ET.tostring(root, encoding="unicode") + "\n"


def automode_command(fsm: FSM | str, mission: str | Mission, *, seed: int = DEFAULT_SEED,
                     experiment: str | None = None) -> str:
    """The `automode_main` command line that runs `fsm` in ARGoS, in the file `pfsm export argos --mission M
    -o M.argos` writes (`experiment` names another file). pfsm's parser reads this line back as the FSM."""
    name = get_mission(mission).name
    text = emit_fsm(fsm if isinstance(fsm, FSM) else parse_fsm(fsm), with_id=False)
    return f"automode_main -n -c {experiment or name + '.argos'} --seed {seed} --fsm-config {text}"
