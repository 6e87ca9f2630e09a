"""Aggregation with two spots: o_t = max(N1, N2) / N, the fraction of robots on the fuller black spot."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
import numpy.typing as npt

from sim.missions.base import BLACK, GRAY, Arena, Disc, LoopFunctions, Mission, MissionRun, dodecagon_walls

SPOT_RADIUS = 0.3
SPOTS = ((0.55, 0.0), (-0.55, 0.0))  # spot 1 first (it wins ties)


def _arena() -> Arena:
    return Arena(walls=dodecagon_walls(), floor=GRAY,
                 patches=tuple(Disc(c, SPOT_RADIUS, BLACK) for c in SPOTS), light=None)


@dataclass(frozen=True)
class Aggregation(Mission):
    """Aggregation: N_k counts robots whose centre is within 0.3 m of spot k; F = o_T in [0, 1].

    Credit: robot i holds c_i(t) = 1/N while it is on the winning spot (the fuller one, spot 1 on
    a tie), so o_t = sum_i c_i(t); its credit at t is c_i(t) - c_i(t-1), which sums to r_t.
    """

    name: ClassVar[str] = "aggregation"
    summary: ClassVar[str] = "gather on either of two black spots (fraction on the fuller, at the end)"
    loop_functions: ClassVar[LoopFunctions] = LoopFunctions("aggregation_loop_functions",
                                                            "vanilla/libaggregation_loopfunc.so")
    arena: Arena = field(default_factory=_arena)

    def start(self, robots: int) -> MissionRun:
        return _AggregationRun(robots)


class _AggregationRun(MissionRun):
    def __init__(self, robots: int) -> None:
        self.robots = robots
        self.held = np.zeros(robots)

    def step(self, x: npt.NDArray[np.float64], y: npt.NDArray[np.float64]) -> tuple[float, npt.NDArray[np.float64]]:
        y2 = y * y
        r2 = SPOT_RADIUS ** 2
        on1 = (x - SPOTS[0][0]) ** 2 + y2 <= r2  # the spots lie on the x axis
        on2 = (x - SPOTS[1][0]) ** 2 + y2 <= r2
        n1, n2 = int(np.count_nonzero(on1)), int(np.count_nonzero(on2))
        held = (on1 if n1 >= n2 else on2) * (1.0 / self.robots)
        credit = held - self.held
        self.held = held
        return max(n1, n2) / self.robots, credit
