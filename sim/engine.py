"""One simulated run: the tick loop of automode-semantics.md section 4, and `simulate`.

Tick order: (1) apply the wheel commands of the previous step, with noise; (2) physics, 10
sub-steps; (3) RaB routing; (4) sensing; (5) controller step; (6) objective update. All
randomness comes from one `numpy.random.Generator` seeded with the run's seed, drawn in a fixed
order, so a seed gives the same run bit for bit, in any process.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from sim import sensors as S
from sim._kernels import sense
from sim.behaviours import Controller
from sim.errors import MissionError
from sim.fsm import FSM, MAX_TRANSITIONS, emit_fsm, parse_fsm
from sim.missions import Mission, get_mission
from sim.missions.base import Arena, Disc
from sim.physics import PhysicsWorld
from sim.trace import Trace
from sim.version import SIMULATOR_VERSION  # noqa: F401 (the engine's version, importable from here too)

DEFAULT_STEPS = 2500  # Vanilla's 250 s; a mission may set its own (`Mission.default_steps`)
DEFAULT_ROBOTS = 20
MAX_ROBOTS = 256  # neighbour counts are stored as uint8
WHEEL_NOISE = 0.05  # each wheel speed is multiplied by (1 + N(0, 0.05)) every tick
PLACEMENT_RADIUS = 1.2
PLACEMENT_TRIES = 10_000  # per robot, before giving up


@dataclass(frozen=True, eq=False)
class RunResult:
    """One run: the score F = o_T, the objective o_t, the reward r_t, the per-robot credit and the trace."""

    score: float
    objective: npt.NDArray[np.float64]  # (T,)
    reward: npt.NDArray[np.float64]  # (T,)
    credit: npt.NDArray[np.float64]  # (R, T)
    trace: Trace


def sensing_draws(robots: int) -> int:
    """U(0, 1) draws of tick steps 3-4: sensor noise (R * 19), message loss (R * R), exploration turns (R)."""
    return robots * 19 + robots * robots + robots


def initial_poses(rng: np.random.Generator, robots: int, walls: S.WallSet, radius: float = PLACEMENT_RADIUS,
                  waiting: tuple[float, float] | None = None) -> tuple[npt.NDArray[np.float64], ...]:
    """AutoMoDe's placement: a, b ~ U(0, 1) swapped so a <= b, position b R (cos 2 pi a/b, sin 2 pi a/b),
    heading U(0, 2 pi); redrawn while the robot overlaps an earlier robot or a wall.

    `waiting`: where the robots not yet placed wait, as ARGoS's placeholders do (demiurge stacks them
    at (0.4, -0.6)); every robot but the last also redraws when it overlaps that point. pfsm's runs
    leave it None (docs/missions.md: benchmarks/analyses/placeholder_exclusion.py measured its effect)."""
    xs, ys, thetas = np.zeros(robots), np.zeros(robots), np.zeros(robots)
    for i in range(robots):
        for _ in range(PLACEMENT_TRIES):
            a, b = rng.random(2)
            if a > b:
                a, b = b, a
            angle = 2.0 * math.pi * a / b if b > 0.0 else 0.0
            x, y = b * radius * math.cos(angle), b * radius * math.sin(angle)
            theta = rng.uniform(0.0, 2.0 * math.pi)
            free = i == 0 or np.min((xs[:i] - x) ** 2 + (ys[:i] - y) ** 2) >= (2 * S.ROBOT_RADIUS) ** 2
            if waiting is not None and i < robots - 1:
                free = free and (x - waiting[0]) ** 2 + (y - waiting[1]) ** 2 >= (2 * S.ROBOT_RADIUS) ** 2
            if free and (len(walls) == 0 or walls.distance(np.array([complex(x, y)])).min() >= S.ROBOT_RADIUS):
                xs[i], ys[i], thetas[i] = x, y, theta
                break
        else:
            raise MissionError(f"cannot place {robots} robots in the arena (robot {i} found no free spot)")
    return xs, ys, thetas


def _patch_table(arena: Arena) -> npt.NDArray[np.float64]:
    """Floor patches as rows (kind, 4 numbers, colour) for the sensor kernel: kind 0 disc (cx, cy, r, -),
    kind 1 rectangle (xmin, xmax, ymin, ymax)."""
    rows = [[0.0, *p.center, p.radius, 0.0, p.colour] if isinstance(p, Disc)
            else [1.0, p.xmin, p.xmax, p.ymin, p.ymax, p.colour] for p in arena.patches]
    return np.array(rows, dtype=np.float64).reshape(len(rows), 6)


class Simulation:
    """A run in progress: physics world, sensors' state, controllers and the mission's objective.

    `poses` (x, y, theta arrays) replaces the random initial placement (tests use it).
    """

    def __init__(self, fsm: FSM | str, mission: str | Mission, seed: int | np.random.Generator, *,
                 robots: int = DEFAULT_ROBOTS,
                 poses: tuple[npt.ArrayLike, npt.ArrayLike, npt.ArrayLike] | None = None) -> None:
        self.fsm = parse_fsm(fsm) if isinstance(fsm, str) else fsm
        self.mission = get_mission(mission)
        if not 1 <= robots <= MAX_ROBOTS:
            raise MissionError(f"robots is {robots}, allowed range 1..{MAX_ROBOTS}")
        self.rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        self.robots = robots
        arena = self.mission.arena
        self.arena = arena
        self.walls = S.WallSet.from_walls(arena.walls)
        # Walls that can cut the line between two robots: not the convex border, taller than the RaB.
        self.rab_walls = self.walls.subset(~self.walls.boundary & (self.walls.height > S.RAB_ELEVATION))
        if poses is None:
            poses = initial_poses(self.rng, robots, self.walls)
        x, y, theta = (np.asarray(p, dtype=np.float64) for p in poses)
        if x.shape != (robots,) or y.shape != (robots,) or theta.shape != (robots,):
            raise MissionError(f"poses must be three arrays of {robots} values")
        self.world = PhysicsWorld(arena, x, y, theta)
        self.controller = Controller(self.fsm, robots)
        self.objective_run = self.mission.start(robots)
        # Arrays for the compiled sensor kernel.
        w = self.walls
        self._wall = np.stack([w.c.real, w.c.imag, w.rot.real, w.rot.imag, w.hl, w.ht, w.height,
                               (~w.boundary & (w.height > S.RAB_ELEVATION)).astype(np.float64)], axis=1)
        lt = arena.light
        self._env = np.array([*(lt.position if lt is not None else (0.0, 0.0, 0.0)),
                              lt.intensity if lt is not None else 0.0, arena.floor, S.RAB_LOSS])
        self._patches = _patch_table(arena)
        self.ground_history = np.full((robots, 3 * S.GROUND_HISTORY), 0.5)  # RM 1.2: initially gray
        self.rab_buffer = np.zeros((S.RAB_TTL, robots, 2))
        # Kernel outputs: readings (R, 21) = proximity 0:8, light 8:16, ground values 16:19, RaB vector
        # 19:21 (without alpha); ints (R, 2) = ground class, neighbour count; received (R, R).
        self._sensed = np.zeros((robots, 21))
        self._ints = np.zeros((robots, 2), dtype=np.intp)  # intp: cheapest as index arrays
        self._ints[:, 0] = 1
        self.received = np.zeros((robots, robots), dtype=bool)
        self._prox = self._sensed[:, 0:8]
        self._light_r = self._sensed[:, 8:16]
        self._ground_values = self._sensed[:, 16:19]
        self._rab = self._sensed[:, 19:21]
        self._gclass = self._ints[:, 0]
        self._nb = self._ints[:, 1]
        self.wheels = np.zeros((robots, 2))  # the commands chosen in the previous step
        self._draws = sensing_draws(robots)
        self.t = 0

    def tick(self) -> tuple:
        """One control step; returns (state, checked, fired, next_state, neighbours, ground, o_t, credit)."""
        rng = self.rng
        R = self.robots
        world = self.world
        # 1.-2. wheel commands of the previous step, with noise; physics
        world.step(self.wheels, rng.standard_normal((R, 2)), WHEEL_NOISE)
        # 3.-4. RaB routing and sensing: sensor noise (R, 19), message loss (R, R), exploration turns (R,)
        u = rng.random(self._draws)
        self.sense(u)
        # 5. controller
        self.wheels, state, checked, fired, nxt = self.controller.step(
            self._prox, self._light_r, self._rab, self._nb, self._gclass, u[-R:], rng)
        # 6. objective
        objective, credit = self.objective_run.step(world.x, world.y)
        self.t += 1
        return state, checked, fired, nxt, self._nb, self._gclass, objective, credit

    def sense(self, u: npt.NDArray[np.float64] | None = None) -> None:
        """RaB routing and sensing (tick steps 3-4) at the current poses, from U(0, 1) draws `u`.

        u holds R * 19 sensor-noise draws (0.5 means no noise), then R * R message-loss draws (a
        message is lost when its draw is < 0.85), then R exploration draws; None draws them.
        The RaB buffer slot and the ground history slot advance with `t`, which only `tick` moves.
        """
        if u is None:
            u = self.rng.random(self._draws)
        w = self.world
        sense(w.x, w.y, w.theta, self._wall, self._patches, self._env, u, self.ground_history,
              self.rab_buffer, self.t, self._sensed, self._ints, self.received)

    @property
    def prox(self) -> npt.NDArray[np.float64]:
        """Proximity readings (R, 8) sensed in the last tick."""
        return self._prox

    @property
    def light(self) -> npt.NDArray[np.float64]:
        """Light readings (R, 8) sensed in the last tick."""
        return self._light_r

    @property
    def ground_values(self) -> npt.NDArray[np.float64]:
        """Ground sensor values (R, 3) of the last tick (before the RM 1.2 history)."""
        return self._ground_values

    @property
    def ground_class(self) -> npt.NDArray[np.intp]:
        """RM 1.2 ground class (R,) of the last tick: 0 black, 1 gray, 2 white."""
        return self._gclass

    @property
    def neighbours(self) -> npt.NDArray[np.intp]:
        """Distinct senders received in the last tick (R,)."""
        return self._nb

    @property
    def rab_vector(self) -> npt.NDArray[np.float64]:
        """RaB vector without alpha (R, 2), summed over the message buffer, in the robot frame."""
        return self._rab

    def poses(self) -> npt.NDArray[np.float64]:
        """Current (R, 3) x, y, heading in (-pi, pi]."""
        w = self.world
        return np.stack([w.x, w.y, np.angle(w.h)], axis=1)

    def run(self, steps: int, *, record_poses: bool = False, seed: int | None = None) -> RunResult:
        """Run `steps` control steps and collect the trace (per-robot arrays shaped (robots, steps))."""
        if steps < 1:
            raise MissionError(f"steps is {steps}, must be at least 1")
        R = self.robots
        cols = {name: np.empty((steps, R), dtype=dt) for name, dt in
                (("state", np.int8), ("next_state", np.int8), ("checked", np.bool_), ("fired", np.int8),
                 ("neighbours", np.uint8), ("ground", np.uint8))}
        objective = np.empty(steps)
        credit = np.empty((steps, R))
        poses = np.empty((steps, R, 3), dtype=np.float32) if record_poses else None
        st, nx, ck, fi, nb, gr = (cols[k] for k in ("state", "next_state", "checked", "fired", "neighbours",
                                                      "ground"))
        tick = self.tick
        for t in range(steps):
            st[t], ck[t], fi[t], nx[t], nb[t], gr[t], objective[t], credit[t] = tick()
            if poses is not None:
                poses[t] = self.poses()
        reward = np.diff(objective, prepend=0.0)
        arrays = {name: np.ascontiguousarray(a.T) for name, a in cols.items()}
        credit_rt = np.ascontiguousarray(credit.T)
        score = float(objective[-1])
        trace = Trace(**arrays, score=score, objective=objective, reward=reward, credit=credit_rt,
                      poses=poses, seed=seed, param_used=self.controller.param_used.copy(),
                      turns=self.controller.turns)
        return RunResult(score=score, objective=objective, reward=reward, credit=credit_rt, trace=trace)


def simulate(fsm: FSM | str, mission: str | Mission, seed: int, *, steps: int | None = None,
             robots: int = DEFAULT_ROBOTS, record_poses: bool = False) -> RunResult:
    """Simulate one run of `fsm` in `mission` (all randomness from `np.random.default_rng(seed)`), of
    `steps` control steps (default: the mission's `default_steps`).

    Raises FSMError for bad FSM text and MissionError for an unknown mission or bad options.
    """
    sim = Simulation(fsm, mission, np.random.default_rng(seed), robots=robots)
    try:
        return sim.run(sim.mission.default_steps if steps is None else steps, record_poses=record_poses,
                       seed=int(seed))
    finally:
        sim.world.close()


def transition_draws(mission: str | Mission, seed: int, steps: int, robots: int = DEFAULT_ROBOTS
                     ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """The two (steps, robots, MAX_TRANSITIONS) U(0, 1) blocks `sample_transitions` draws in a run of `seed`.

    Regenerated from the seed without simulating: the stream's order (placement, then per tick
    wheel noise, sensing draws and the two blocks, as `Simulation` draws them) does not depend on
    the FSM, as long as it has a transition (one without any draws no blocks). `sim.replay`
    uses them to replay a variant's decisions on the current FSM's trace.
    """
    rng = np.random.default_rng(seed)
    initial_poses(rng, robots, S.WallSet.from_walls(get_mission(mission).arena.walls))
    n = sensing_draws(robots)
    success = np.empty((steps, robots, MAX_TRANSITIONS))
    keys = np.empty((steps, robots, MAX_TRANSITIONS))
    for t in range(steps):
        rng.standard_normal((robots, 2))
        rng.random(n)
        rng.random(out=success[t])
        rng.random(out=keys[t])
    return success, keys


def canonical_fsm(fsm: FSM | str) -> str:
    """The canonical text of an FSM (as `emit_fsm`), parsing it first if it is text."""
    return emit_fsm(parse_fsm(fsm) if isinstance(fsm, str) else fsm)
