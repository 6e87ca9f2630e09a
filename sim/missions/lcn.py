"""AutoMoDe-Chocolate LCN, largest covering network: F = the area the largest network covers, at the end.

Two robots are connected when their centres are less than 0.35 m apart; the network is the
largest connected component (the first in robot order on a tie). F is the area, in m^2, of the
union of 0.25 m discs around its robots, within 1.2 m of the arena's centre. ARGoS estimates that
area with Monte Carlo points in the network's bounding box; pfsm computes it exactly
(`sim.missions._coverage.union_area_in_disc`), so ARGoS's bounding-box quirk (its max x and y
start at 0) changes nothing here.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
import numpy.typing as npt

from sim.missions.base import GRAY, Arena, Light, LoopFunctions, Mission, MissionRun, PositionRun, dodecagon_walls

LINK = 0.35  # communication distance
SENSING = 0.25  # the radius each robot covers
AREA_RADIUS = 1.2  # only points closer than this to the centre count
LIGHT = Light((0.0, 1.5, 0.4), 2.0)


def network_area(x: npt.NDArray[np.float64], y: npt.NDArray[np.float64]) -> float:
    """F of robots at (x, y)."""
    from sim.missions._coverage import components, largest_component, union_area_in_disc  # numba, loaded late
    net = largest_component(components(x, y, LINK))
    return float(union_area_in_disc(np.ascontiguousarray(x[net]), np.ascontiguousarray(y[net]), SENSING,
                                    AREA_RADIUS))


@dataclass(frozen=True)
class LCN(Mission):
    """LCN: form one connected network that covers as much as possible. o_t is F of the positions at step t."""

    name: ClassVar[str] = "lcn"
    summary: ClassVar[str] = "form the largest connected network (the area it covers at the end, m^2)"
    default_steps: ClassVar[int] = 1200
    loop_functions: ClassVar[LoopFunctions] = LoopFunctions("chocolate_lcn_loop_functions",
                                                            "chocolate/LCN/libchocolate_lcn_loopfunc.so")
    arena: Arena = field(default_factory=lambda: Arena(walls=dodecagon_walls(), floor=GRAY, light=LIGHT))

    def start(self, robots: int) -> MissionRun:
        return PositionRun(robots, network_area)
