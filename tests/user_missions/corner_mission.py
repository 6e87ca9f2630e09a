"""A mission defined outside pfsm, as a researcher writes one (docs/missions.md's worked example):
gather in the white corner, o_t = robot-steps with the centre in the quarter-disc x > 0.5, y > 0.5."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from sim.missions import Arena, Disc, Light, LoopFunctions, Mission, MissionRun
from sim.missions.base import GRAY, WHITE, dodecagon_walls


def _arena() -> Arena:
    return Arena(walls=dodecagon_walls(), floor=GRAY, patches=(Disc((0.8, 0.8), 0.4, WHITE),),
                 light=Light((0.0, 1.5, 0.4), 2.0))


@dataclass(frozen=True)
class Corner(Mission):
    """Robot-steps on the white disc in the corner; credit 1 to each robot on it."""

    name: ClassVar[str] = "corner"
    summary: ClassVar[str] = "gather on the white corner disc"
    default_steps: ClassVar[int] = 300
    loop_functions: ClassVar[LoopFunctions] = LoopFunctions("corner_loop_functions", "mine/libcorner_loopfunc.so")
    arena: Arena = field(default_factory=_arena)

    def start(self, robots: int) -> MissionRun:
        return CornerRun()


class CornerRun(MissionRun):
    def __init__(self) -> None:
        self.total = 0.0

    def step(self, x, y):
        on = (x - 0.8) ** 2 + (y - 0.8) ** 2 <= 0.16
        self.total += float(on.sum())
        return self.total, on.astype(np.float64)


class NotAMission:
    name = "nope"


@dataclass(frozen=True)
class BadStep(Corner):
    """Breaks the contract: step returns a bare number."""

    name: ClassVar[str] = "bad-step"

    def start(self, robots: int) -> MissionRun:
        class Run(MissionRun):
            def step(self, x, y):
                return 1.0

        return Run()
