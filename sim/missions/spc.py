"""AutoMoDe-Chocolate SPC, surface and perimeter coverage: F = d_A / 0.08 + d_P / 0.06 at the end, minimised.

- d_A: the mean distance from a point of the white square to the closest robot whose centre is
  on the square (bounds included), each capped at 0.85;
- d_P: the mean distance from a point of the black disc's perimeter to the closest robot whose
  centre is 0.26 to 0.34 m from the disc's centre, each capped at 0.6.

No robot on either area gives 0.85 / 0.08 + 0.6 / 0.06 = 20.625. ARGoS averages 1,000 random
points for each; pfsm integrates the same uniform distributions by midpoint rules (24 x 24 points
in the square, 180 on the perimeter), whose errors (< 0.002 and < 0.0003 in F) are far below
ARGoS's sampling noise (about 0.04 and 0.09). pfsm maximises, so its objective is -F; `score`
prints F as ARGoS does.
"""

from __future__ import annotations

import math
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
    LoopFunctions,
    Mission,
    MissionRun,
    PositionRun,
    Rect,
    dodecagon_walls,
    midpoints,
)

SQUARE_CENTRE = (-0.6, 0.0)
SQUARE_SIDE = 0.6
DISC_CENTRE = (0.6, 0.0)
DISC_RADIUS = 0.3
BAND = (0.26, 0.34)  # the perimeter band: 0.3 +- the loop functions' robot radius, 0.04
CAP_AREA, CAP_PERIMETER = 0.85, 0.6
D_OPT_AREA, D_OPT_PERIMETER = 0.08, 0.06
SQUARE_POINTS, PERIMETER_POINTS = 24, 180
XMIN, XMAX = SQUARE_CENTRE[0] - SQUARE_SIDE / 2, SQUARE_CENTRE[0] + SQUARE_SIDE / 2
YMIN, YMAX = SQUARE_CENTRE[1] - SQUARE_SIDE / 2, SQUARE_CENTRE[1] + SQUARE_SIDE / 2


def _square_points() -> tuple[npt.NDArray[np.float64], ...]:
    px, py = np.meshgrid(midpoints(XMIN, XMAX, SQUARE_POINTS), midpoints(YMIN, YMAX, SQUARE_POINTS))
    return px.ravel(), py.ravel(), np.full(SQUARE_POINTS ** 2, 1.0 / SQUARE_POINTS ** 2)


def _perimeter_points() -> tuple[npt.NDArray[np.float64], ...]:
    a = midpoints(0.0, 2.0 * math.pi, PERIMETER_POINTS)
    return (DISC_CENTRE[0] + DISC_RADIUS * np.cos(a), DISC_CENTRE[1] + DISC_RADIUS * np.sin(a),
            np.full(PERIMETER_POINTS, 1.0 / PERIMETER_POINTS))


SQUARE = _square_points()
PERIMETER = _perimeter_points()


def _arena() -> Arena:
    patches = (Rect(XMIN, XMAX, YMIN, YMAX, WHITE), Disc(DISC_CENTRE, DISC_RADIUS, BLACK))
    return Arena(walls=dodecagon_walls(), floor=GRAY, patches=patches, light=None)


def distances(x: npt.NDArray[np.float64], y: npt.NDArray[np.float64]) -> tuple[float, float]:
    """(d_A, d_P) of robots at (x, y)."""
    from sim.missions._coverage import mean_capped_distance  # numba: loaded with the engine, not with the registry
    on_square = (x >= XMIN) & (x <= XMAX) & (y >= YMIN) & (y <= YMAX)
    r = np.sqrt((x - DISC_CENTRE[0]) ** 2 + (y - DISC_CENTRE[1]) ** 2)  # as ARGoS computes the length
    on_band = (r >= BAND[0]) & (r <= BAND[1])
    d_area = mean_capped_distance(*SQUARE, np.ascontiguousarray(x[on_square]), np.ascontiguousarray(y[on_square]),
                                  CAP_AREA)
    d_perimeter = mean_capped_distance(*PERIMETER, np.ascontiguousarray(x[on_band]), np.ascontiguousarray(y[on_band]),
                                       CAP_PERIMETER)
    return d_area, d_perimeter


def negated_score(x: npt.NDArray[np.float64], y: npt.NDArray[np.float64]) -> float:
    """pfsm's objective: -F."""
    d_area, d_perimeter = distances(x, y)
    return -(d_area / D_OPT_AREA + d_perimeter / D_OPT_PERIMETER)


@dataclass(frozen=True)
class SPC(Mission):
    """SPC: cover the white square and the black disc's perimeter. o_t is -F of the positions at step t."""

    name: ClassVar[str] = "spc"
    summary: ClassVar[str] = "cover the white square and the black disc's rim (a distance, minimised)"
    default_steps: ClassVar[int] = 1200
    minimise: ClassVar[bool] = True
    loop_functions: ClassVar[LoopFunctions] = LoopFunctions("chocolate_spc_loop_functions",
                                                            "chocolate/SPC/libchocolate_spc_loopfunc.so")
    arena: Arena = field(default_factory=_arena)

    def start(self, robots: int) -> MissionRun:
        return PositionRun(robots, negated_score)
