"""Shelter with constrained access (SCA): o_t = sum over the steps so far of the robots in the shelter."""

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
    CountRun,
    Disc,
    Light,
    LoopFunctions,
    Mission,
    MissionRun,
    Rect,
    box_wall,
    dodecagon_walls,
)

SHELTER_HALF_X = 0.3
SHELTER_HALF_Y = 0.075
WALL_HEIGHT = 0.2
SHELTER_WALLS = (
    box_wall(-0.325, 0.325, -0.125, -0.075, WALL_HEIGHT),  # back wall; the opening faces +y
    box_wall(0.2875, 0.3375, -0.125, 0.075, WALL_HEIGHT),
    box_wall(-0.3375, -0.2875, -0.125, 0.075, WALL_HEIGHT),
)
SPOTS = ((0.8, -0.1), (-0.8, -0.1))
SPOT_RADIUS = 0.3
LIGHT = Light((0.0, 1.5, 0.4), 2.0)


def _arena() -> Arena:
    patches = (Rect(-SHELTER_HALF_X, SHELTER_HALF_X, -SHELTER_HALF_Y, SHELTER_HALF_Y, WHITE),) + \
        tuple(Disc(c, SPOT_RADIUS, BLACK) for c in SPOTS)
    return Arena(walls=dodecagon_walls() + SHELTER_WALLS, floor=GRAY, patches=patches, light=LIGHT)


@dataclass(frozen=True)
class Shelter(Mission):
    """SCA: a robot is in the shelter when its centre has |x| < 0.3 and |y| < 0.075; r_t is the number
    of robots in it at step t, F = o_T. Credit: 1 to each robot in the shelter at that step."""

    name: ClassVar[str] = "shelter"
    summary: ClassVar[str] = "Chocolate SCA: gather in the white shelter, open on the light's side (robot-steps inside)"
    # the SCA loop functions build the shelter's three walls in Init()
    loop_functions: ClassVar[LoopFunctions] = LoopFunctions(
        "chocolate_sca_loop_functions", "chocolate/SCA/libchocolate_sca_loopfunc.so", builds_interior_walls=True)
    arena: Arena = field(default_factory=_arena)

    def start(self, robots: int) -> MissionRun:
        return CountRun(in_shelter)


def in_shelter(x: npt.NDArray[np.float64], y: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
    """Robots whose centre is in the shelter rectangle (bounds excluded)."""
    return (np.abs(x) < SHELTER_HALF_X) & (np.abs(y) < SHELTER_HALF_Y)
