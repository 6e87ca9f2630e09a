"""Missions by name: `get_mission("foraging")`. Adding a mission touches only this folder."""

from __future__ import annotations

from collections.abc import Callable

from sim.errors import MissionError
from sim.missions.aggregation import Aggregation
from sim.missions.base import Arena, Disc, Light, Mission, MissionRun, Rect, Wall
from sim.missions.foraging import Foraging
from sim.missions.shelter import Shelter

MISSIONS: dict[str, Callable[[], Mission]] = {
    Aggregation.name: Aggregation,
    Foraging.name: Foraging,
    Shelter.name: Shelter,
}


def mission_names() -> list[str]:
    """The registered mission names, sorted."""
    return sorted(MISSIONS)


def get_mission(name: str | Mission) -> Mission:
    """The mission registered as `name` (a Mission is returned as is); MissionError lists the valid names."""
    if isinstance(name, Mission):
        return name
    try:
        return MISSIONS[name]()
    except (KeyError, TypeError):
        raise MissionError(f"unknown mission {name!r}; valid missions: {', '.join(mission_names())}") from None


__all__ = ["Arena", "Disc", "Light", "Mission", "MissionRun", "Rect", "Wall", "MISSIONS", "get_mission",
           "mission_names"]
