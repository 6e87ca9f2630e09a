"""AutoMoDe-Chocolate CFA, coverage with forbidden areas: F = max(0, 100 (2.5 - E[d])) at the end of the run.

E[d] is the mean distance from a point of the arena to the closest robot that is not on a black
(forbidden) disc, for points p = (r cos a, r sin a) with r ~ U(0, 1.2), a ~ U(0, 2 pi), each
distance capped at 2.5. This is the loop function's intended sum: its code assigns `total = d`
where it means `total += d`, so ARGoS scores every controller about 250 (docs/missions.md).
ARGoS averages 10,000 random points; pfsm integrates the same distribution by a 24 x 48 midpoint
rule in (r, a), whose error (< 0.025 in F) is a fifth of ARGoS's own sampling noise.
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
    Arena,
    Disc,
    Light,
    LoopFunctions,
    Mission,
    MissionRun,
    PositionRun,
    dodecagon_walls,
    midpoints,
)

FORBIDDEN = ((0.5, 0.5), (0.5, -0.5), (-0.5, 0.0))
FORBIDDEN_RADIUS = 0.3
LIGHT = Light((0.0, -1.5, 0.4), 3.0)
POINTS_RADIUS = 1.2  # the robots' placement radius, which the loop functions draw the points in
CAP = 2.5  # "the diameter of the arena": the distance when no robot counts
RADII, ANGLES = 24, 48


def _points() -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    r, a = np.meshgrid(midpoints(0.0, POINTS_RADIUS, RADII), midpoints(0.0, 2.0 * math.pi, ANGLES), indexing="ij")
    return (r * np.cos(a)).ravel(), (r * np.sin(a)).ravel(), np.full(RADII * ANGLES, 1.0 / (RADII * ANGLES))


POINTS = _points()


def _arena() -> Arena:
    patches = tuple(Disc(c, FORBIDDEN_RADIUS, BLACK) for c in FORBIDDEN)
    return Arena(walls=dodecagon_walls(), floor=GRAY, patches=patches, light=LIGHT)


def coverage(x: npt.NDArray[np.float64], y: npt.NDArray[np.float64]) -> float:
    """F of robots at (x, y): robots on a forbidden disc (distance <= 0.3) do not count."""
    from sim.missions._coverage import mean_capped_distance  # numba: loaded with the engine, not with the registry
    forbidden = np.zeros(len(x), dtype=bool)
    for cx, cy in FORBIDDEN:
        forbidden |= np.sqrt((x - cx) ** 2 + (y - cy) ** 2) <= FORBIDDEN_RADIUS  # as ARGoS rounds it
    keep = ~forbidden
    expected = mean_capped_distance(*POINTS, np.ascontiguousarray(x[keep]), np.ascontiguousarray(y[keep]), CAP)
    return max(0.0, 100.0 * (CAP - expected))


@dataclass(frozen=True)
class CFA(Mission):
    """CFA: spread over the arena, off the three black discs. o_t is F of the positions at step t."""

    name: ClassVar[str] = "cfa"
    summary: ClassVar[str] = "cover the arena, off three black forbidden areas (coverage at the end)"
    default_steps: ClassVar[int] = 1200
    loop_functions: ClassVar[LoopFunctions] = LoopFunctions("chocolate_cfa_loop_functions",
                                                            "chocolate/CFA/libchocolate_cfa_loopfunc.so")
    argos_warning: ClassVar[str] = (
        "the upstream CFA loop functions score every controller about 250: ChocolateCFALoopFunc.cpp's "
        "GetExpectedDistance() writes 'fTotalDistance = ' where it means 'fTotalDistance += '; fix that one "
        "character and rebuild before comparing CFA scores with pfsm's")
    arena: Arena = field(default_factory=_arena)

    def start(self, robots: int) -> MissionRun:
        return PositionRun(robots, coverage)
