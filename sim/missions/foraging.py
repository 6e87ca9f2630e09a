"""Foraging with two food sources and a white nest under a light: o_t = items delivered so far."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
import numpy.typing as npt

from sim.missions.base import (
    BLACK,
    GRAY,
    WHITE,
    Arena,
    Disc,
    Light,
    LoopFunctions,
    Mission,
    MissionRun,
    Rect,
    dodecagon_walls,
)

FOOD_RADIUS = 0.15
FOOD_X = 0.75  # the two food discs are centred at (+-FOOD_X, 0)
FOOD = ((FOOD_X, 0.0), (-FOOD_X, 0.0))
NEST_Y = -0.6  # the nest is y <= NEST_Y
LIGHT = Light((0.0, -1.25, 0.75), 5.0)


def _arena() -> Arena:
    patches = (Rect(-1.5, 1.5, -1.5, NEST_Y, WHITE),) + tuple(Disc(c, FOOD_RADIUS, BLACK) for c in FOOD)
    return Arena(walls=dodecagon_walls(), floor=GRAY, patches=patches, light=LIGHT)


@dataclass(frozen=True)
class Foraging(Mission):
    """Foraging: a robot whose centre enters a food disc picks an item; when a carrying robot's centre
    has y <= -0.6 it drops the item and o_t grows by 1. Credit: 1 to the robot that delivered."""

    name: ClassVar[str] = "foraging"
    summary: ClassVar[str] = "carry items from two black food sources to the white nest under the light"
    loop_functions: ClassVar[LoopFunctions] = LoopFunctions("foraging_loop_functions",
                                                            "vanilla/libforaging_loopfunc.so")
    arena: Arena = field(default_factory=_arena)

    def start(self, robots: int) -> MissionRun:
        return _ForagingRun(robots)


class _ForagingRun(MissionRun):
    def __init__(self, robots: int) -> None:
        self.carrying = np.zeros(robots, dtype=bool)
        self.items = 0

    def step(self, x: npt.NDArray[np.float64], y: npt.NDArray[np.float64]) -> tuple[float, npt.NDArray[np.float64]]:
        delivered = self.carrying & (y <= NEST_Y)
        dx = np.abs(x) - FOOD_X  # distance to the nearer food disc centre, using their mirror symmetry
        on_food = dx * dx + y * y < FOOD_RADIUS ** 2
        self.carrying = (self.carrying ^ delivered) | on_food
        self.items += int(np.count_nonzero(delivered))
        return float(self.items), delivered.astype(np.float64)
