"""Missions by name: `get_mission("foraging")`, or a mission of the user's own.

A mission is found, in order, among pfsm's own (this folder), among the installed packages'
entry points of the group `pfsm.missions` (`name = "package.module:ClassName"`), or as a
`module:ClassName` spec whose module Python can import (the current directory included, as
`python -m` does). The spec is what runs travel with: a worker process resolves it again, so a
mission passed as an object is known by `mission_key(mission)`.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import inspect
import os
import sys
from collections.abc import Callable

import numpy as np

from sim.errors import MissionError
from sim.missions.aac import AAC
from sim.missions.aggregation import Aggregation
from sim.missions.base import Arena, Disc, Light, LoopFunctions, Mission, MissionRun, PositionRun, Rect, Wall
from sim.missions.cfa import CFA
from sim.missions.foraging import Foraging
from sim.missions.lcn import LCN
from sim.missions.shelter import Shelter
from sim.missions.spc import SPC

ENTRY_POINT_GROUP = "pfsm.missions"

MISSIONS: dict[str, Callable[[], Mission]] = {m.name: m for m in (Aggregation, Foraging, Shelter, AAC, CFA, LCN, SPC)}
_LOADED: dict[str, type[Mission]] = {}  # specs and entry points resolved in this process


def mission_names() -> list[str]:
    """pfsm's own mission names and the installed entry points', sorted."""
    return sorted(set(MISSIONS) | {ep.name for ep in _entry_points()})


def get_mission(name: str | Mission) -> Mission:
    """The mission `name` (a Mission is returned as is). MissionError, one line, for an unknown name, a
    module that fails to import, or a class that breaks the mission contract."""
    if isinstance(name, Mission):
        return name
    if not isinstance(name, str):
        raise MissionError(f"a mission is a name or a Mission, got {type(name).__name__}")
    if name in MISSIONS:
        return MISSIONS[name]()
    cls = _LOADED.get(name) or _load(name)
    _LOADED[name] = cls
    return cls()


def mission_key(mission: str | Mission) -> str:
    """The string that `get_mission` resolves to this mission in any process: its name for pfsm's own
    and for entry points, `module:ClassName` for a user's class."""
    if isinstance(mission, str):
        get_mission(mission)  # fail early on a bad name
        return mission
    cls = type(mission)
    if MISSIONS.get(mission.name) is cls:
        return mission.name
    for key, loaded in _LOADED.items():
        if loaded is cls:
            return key
    key = f"{cls.__module__}:{cls.__qualname__}"
    if cls.__module__ == "__main__" or "<locals>" in cls.__qualname__:
        raise MissionError(f"mission class {cls.__qualname__} must be defined at the top level of an importable "
                           f"module, so that worker processes can find it (it is in {cls.__module__})")
    return key


def _entry_points() -> list[importlib.metadata.EntryPoint]:
    return list(importlib.metadata.entry_points(group=ENTRY_POINT_GROUP))


def _load(spec: str) -> type[Mission]:
    """The class of an entry point named `spec` or of a `module:ClassName` spec, checked."""
    for ep in _entry_points():
        if ep.name == spec:
            return _checked(_import(ep.value, f"entry point {spec!r} ({ep.value})"), spec)
    if ":" not in spec:
        raise MissionError(f"unknown mission {spec!r}; valid missions: {', '.join(mission_names())}, "
                           f"or module:ClassName for a mission of your own")
    return _checked(_import(spec, f"mission {spec!r}"), spec)


def _import(spec: str, what: str) -> object:
    module_name, _, attribute = spec.partition(":")
    if not module_name or not attribute:
        raise MissionError(f"{what}: expected module:ClassName")
    if os.getcwd() not in sys.path and "" not in sys.path:
        sys.path.append(os.getcwd())  # a module beside the user, as `python -m` finds it
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # any failure of the user's module is one line
        raise MissionError(f"{what}: cannot import {module_name!r}: {type(exc).__name__}: {exc}") from None
    obj: object = module
    for part in attribute.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError:
            raise MissionError(f"{what}: module {module_name!r} has no {attribute!r}") from None
    return obj


def _checked(obj: object, spec: str) -> type[Mission]:
    """`obj` if it is a Mission class that keeps the contract (checked on two robots at the origin)."""
    if not (inspect.isclass(obj) and issubclass(obj, Mission)):
        raise MissionError(f"mission {spec!r} is not a subclass of sim.missions.Mission")
    if inspect.isabstract(obj):
        raise MissionError(f"mission {spec!r} does not implement start(robots)")
    if not isinstance(getattr(obj, "name", None), str) or not obj.name:
        raise MissionError(f"mission {spec!r} has no name (a class attribute, a non-empty string)")
    try:
        mission = obj()
        if not isinstance(mission.arena, Arena):
            raise MissionError(f"mission {spec!r}: arena must be an Arena, got {type(mission.arena).__name__}")
        if not isinstance(mission.default_steps, int) or mission.default_steps < 1:
            raise MissionError(f"mission {spec!r}: default_steps must be a positive int")
        run = mission.start(2)
        result = run.step(np.zeros(2), np.zeros(2)) if isinstance(run, MissionRun) else None
    except MissionError:
        raise
    except Exception as exc:
        raise MissionError(f"mission {spec!r} fails its contract check: {type(exc).__name__}: {exc}") from None
    if result is None:
        raise MissionError(f"mission {spec!r}: start(robots) must return a MissionRun")
    ok = isinstance(result, tuple) and len(result) == 2
    credit = np.asarray(result[1]) if ok else None
    if not ok or not np.isscalar(result[0]) or credit is None or credit.shape != (2,):
        raise MissionError(f"mission {spec!r}: MissionRun.step(x, y) must return (o_t, credit of shape (robots,))")
    return obj


__all__ = ["Arena", "Disc", "Light", "LoopFunctions", "Mission", "MissionRun", "PositionRun", "Rect", "Wall",
           "MISSIONS", "ENTRY_POINT_GROUP", "get_mission", "mission_key", "mission_names"]
