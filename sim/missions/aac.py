"""AutoMoDe-Chocolate AAC, aggregation with ambient cue: o_t = robot-steps on the black spot so far."""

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
    dodecagon_walls,
)

SPOT_RADIUS = 0.3
BLACK_SPOT = (0.0, 0.6)
WHITE_SPOT = (0.0, -0.6)
LIGHT = Light((0.0, -1.5, 0.4), 3.0)  # on the white spot's side


def _arena() -> Arena:
    # the black spot is painted last: ARGoS checks it first
    patches = (Disc(WHITE_SPOT, SPOT_RADIUS, WHITE), Disc(BLACK_SPOT, SPOT_RADIUS, BLACK))
    return Arena(walls=dodecagon_walls(), floor=GRAY, patches=patches, light=LIGHT)


@dataclass(frozen=True)
class AAC(Mission):
    """AAC: after every step, add the robots whose centre is within 0.3 m of the black spot's centre
    (edge included); F = o_T, at most robots x steps. Credit: 1 to each robot on the spot at that step."""

    name: ClassVar[str] = "aac"
    summary: ClassVar[str] = "aggregate on the black spot; the light is on the white spot's side (robot-steps on black)"
    default_steps: ClassVar[int] = 1200
    loop_functions: ClassVar[LoopFunctions] = LoopFunctions("chocolate_aac_loop_functions",
                                                            "chocolate/AAC/libchocolate_aac_loopfunc.so")
    arena: Arena = field(default_factory=_arena)

    def start(self, robots: int) -> MissionRun:
        return CountRun(on_black_spot)


def on_black_spot(x: npt.NDArray[np.float64], y: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
    """Robots whose centre is within 0.3 m of the black spot's centre, the length computed as ARGoS does."""
    return np.sqrt((x - BLACK_SPOT[0]) ** 2 + (y - BLACK_SPOT[1]) ** 2) <= SPOT_RADIUS
