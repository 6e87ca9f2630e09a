"""Plain arena geometry and the mission contract (automode-semantics.md section 5).

Everything here is pure numpy and plain frozen dataclasses, so a visualiser can draw an arena
without pymunk: `Arena.walls` (boxes with heights), `Arena.patches` (floor discs and rectangles,
painted in order over `Arena.floor`), `Arena.light` (or None). Units: metres and radians; floor
colours are grey levels, 0 black, 0.5 gray, 1 white (what the e-puck ground sensor reads).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import numpy.typing as npt

BLACK = 0.0
GRAY = 0.5
WHITE = 1.0

ARENA_APOTHEM = 1.231  # distance from the centre to the middle of each dodecagon wall (box centre)
ARENA_WALL_LENGTH = 0.66
ARENA_WALL_THICKNESS = 0.01
ARENA_WALL_HEIGHT = 0.08


@dataclass(frozen=True)
class Wall:
    """A static box wall: `length` along direction `angle`, `thickness` across it, `height` above the floor.

    `boundary` marks the walls of the (convex) arena border: robots are always inside, so a
    segment between two robots never crosses them (the engine skips them for line of sight).
    """

    center: tuple[float, float]
    length: float
    thickness: float
    angle: float
    height: float
    boundary: bool = False

    def corners(self) -> tuple[tuple[float, float], ...]:
        """The four corners, counter-clockwise (for drawing and for the physics polygon)."""
        cx, cy = self.center
        c, s = math.cos(self.angle), math.sin(self.angle)
        hl, ht = self.length / 2, self.thickness / 2
        local = ((-hl, -ht), (hl, -ht), (hl, ht), (-hl, ht))
        return tuple((cx + c * u - s * v, cy + s * u + c * v) for u, v in local)


def box_wall(xmin: float, xmax: float, ymin: float, ymax: float, height: float) -> Wall:
    """An axis-aligned box wall given by its extent (long side along x or y, whichever is longer)."""
    cx, cy = (xmin + xmax) / 2, (ymin + ymax) / 2
    dx, dy = xmax - xmin, ymax - ymin
    if dx >= dy:
        return Wall((cx, cy), dx, dy, 0.0, height)
    return Wall((cx, cy), dy, dx, math.pi / 2, height)


def dodecagon_walls() -> tuple[Wall, ...]:
    """The 12 border walls of the reference arena (boxes 0.01 x 0.66 x 0.08; flat sides face +-x, +-y)."""
    walls = []
    for k in range(12):
        phi = k * math.pi / 6
        center = (ARENA_APOTHEM * math.cos(phi), ARENA_APOTHEM * math.sin(phi))
        walls.append(Wall(center, ARENA_WALL_LENGTH, ARENA_WALL_THICKNESS, phi + math.pi / 2,
                          ARENA_WALL_HEIGHT, boundary=True))
    return tuple(walls)


@dataclass(frozen=True)
class Disc:
    """A floor disc of grey level `colour`; a point is inside when its distance to the centre is <= radius."""

    center: tuple[float, float]
    radius: float
    colour: float

    def contains(self, x: npt.NDArray[np.float64], y: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
        return (x - self.center[0]) ** 2 + (y - self.center[1]) ** 2 <= self.radius ** 2


@dataclass(frozen=True)
class Rect:
    """An axis-aligned floor rectangle of grey level `colour` (bounds inclusive; may extend past the walls)."""

    xmin: float
    xmax: float
    ymin: float
    ymax: float
    colour: float

    def contains(self, x: npt.NDArray[np.float64], y: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
        return (x >= self.xmin) & (x <= self.xmax) & (y >= self.ymin) & (y <= self.ymax)


Patch = Disc | Rect


@dataclass(frozen=True)
class Light:
    """A point light at `position` (x, y, z) with ARGoS intensity (the light sensor divides distances by it)."""

    position: tuple[float, float, float]
    intensity: float


@dataclass(frozen=True)
class Arena:
    """Walls, floor and light of a mission: all a simulator or a visualiser needs to know about the world."""

    walls: tuple[Wall, ...]
    floor: float = GRAY
    patches: tuple[Patch, ...] = ()
    light: Light | None = None

    def floor_at(self, x: npt.ArrayLike, y: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Grey level of the floor at points (x, y): the background painted over by the patches in order."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        out = np.full(np.broadcast_shapes(x.shape, y.shape), self.floor)
        for patch in self.patches:
            out[patch.contains(x, y)] = patch.colour
        return out


class MissionRun(ABC):
    """The objective of one run: call `step` once per control step with the robots' centres."""

    @abstractmethod
    def step(self, x: npt.NDArray[np.float64], y: npt.NDArray[np.float64]) -> tuple[float, npt.NDArray[np.float64]]:
        """Update after the physics of a step; return (o_t, credit) where credit (robots,) sums to o_t - o_{t-1}."""


@dataclass(frozen=True)
class LoopFunctions:
    """The ARGoS loop functions that run a mission: `label` as registered, `library` relative to the
    build's `loop-functions` folder, and whether they add the mission's non-boundary walls themselves."""

    label: str
    library: str
    builds_interior_walls: bool = False


class Mission(ABC):
    """A mission: a name, an arena and an objective (F = o_T, r_t = o_t - o_{t-1}).

    pfsm always maximises F. A mission whose ARGoS score is minimised (`minimise`) returns the
    negated score as its objective, and `score` turns F back into the value ARGoS prints.
    """

    name: ClassVar[str]
    arena: Arena
    #: one line for listings and help
    summary: ClassVar[str] = ""
    #: run length when --steps is not given (control steps of 0.1 s)
    default_steps: ClassVar[int] = 2500
    #: ARGoS's score is minimised: the objective is its negation
    minimise: ClassVar[bool] = False
    #: the ARGoS loop functions for `pfsm export argos` (None: the mission cannot be exported)
    loop_functions: ClassVar[LoopFunctions | None] = None
    #: printed by `pfsm export argos` (a known problem of the upstream loop functions)
    argos_warning: ClassVar[str | None] = None

    def score(self, objective: float) -> float:
        """The score as ARGoS prints it, from pfsm's (maximised) objective F."""
        return -objective if self.minimise else objective

    @abstractmethod
    def start(self, robots: int) -> MissionRun:
        """A fresh objective tracker for a run with `robots` robots."""


class CountRun(MissionRun):
    """o_t = robot-steps so far with the centre in a region (`inside(x, y)`: a bool per robot); credit 1 to
    each robot in it at that step."""

    def __init__(self, inside: Callable[[npt.NDArray[np.float64], npt.NDArray[np.float64]], npt.NDArray[np.bool_]]
                 ) -> None:
        self.inside = inside
        self.total = 0.0

    def step(self, x: npt.NDArray[np.float64], y: npt.NDArray[np.float64]) -> tuple[float, npt.NDArray[np.float64]]:
        inside = self.inside(x, y)
        self.total += float(np.count_nonzero(inside))
        return self.total, inside.astype(np.float64)


class PositionRun(MissionRun):
    """o_t = value(x, y) of the positions at step t, for objectives ARGoS computes once at the end of the
    run: F = o_T is that final value, and the steps before give the estimators intermediate rewards.
    No robot owns a share of a coverage, so each robot's credit is r_t / N."""

    def __init__(self, robots: int, value: Callable[[npt.NDArray[np.float64], npt.NDArray[np.float64]], float]) -> None:
        self.robots = robots
        self.value = value
        self.previous = 0.0

    def step(self, x: npt.NDArray[np.float64], y: npt.NDArray[np.float64]) -> tuple[float, npt.NDArray[np.float64]]:
        objective = float(self.value(x, y))
        credit = np.full(self.robots, (objective - self.previous) / self.robots)
        self.previous = objective
        return objective, credit


def midpoints(low: float, high: float, n: int) -> npt.NDArray[np.float64]:
    """The n midpoints of [low, high] cut into n equal cells (a midpoint quadrature rule)."""
    return low + (np.arange(n) + 0.5) * ((high - low) / n)
