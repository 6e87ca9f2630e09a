"""Execution traces: one run (`Trace`) and a stack of runs of one FSM (`TraceSet`), with .npz I/O.

Convention (automode-semantics.md sections 1.3 and 6): at step t a robot is in `state[t]`;
`checked[t]` says whether its conditions were tested (False on entry steps, t = 0 included);
`fired[t]` is the index of the transition that fired (-1: none); `next_state[t]` is the state
after the check (the state of step t+1); `neighbours[t]` and `ground[t]` are the sensor values
the check used. `objective[t]` is o_t and `reward[t] = o_t - o_{t-1}`; `credit[i, t]` is the part
of `reward[t]` earned by robot i, when the mission can tell.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np
import numpy.typing as npt

from sim.errors import TraceError

FORMAT_VERSION = 1

_ROBOT_ARRAYS = {  # name -> dtype of the (robots, steps) arrays
    "state": np.int8,
    "next_state": np.int8,
    "checked": np.bool_,
    "fired": np.int8,
    "neighbours": np.uint8,
    "ground": np.uint8,
}


@dataclass(frozen=True, eq=False)
class Trace:
    """One simulated (or imported) run: per-robot arrays shaped (robots, steps)."""

    state: npt.NDArray[np.int8]
    next_state: npt.NDArray[np.int8]
    checked: npt.NDArray[np.bool_]
    fired: npt.NDArray[np.int8]
    neighbours: npt.NDArray[np.uint8]
    ground: npt.NDArray[np.uint8]
    score: float
    objective: npt.NDArray[np.float64] | None = None  # (steps,)
    reward: npt.NDArray[np.float64] | None = None  # (steps,)
    credit: npt.NDArray[np.float64] | None = None  # (robots, steps)
    poses: npt.NDArray[np.float32] | None = None  # (steps, robots, 3): x, y, heading after the step
    seed: int | None = None

    @property
    def robots(self) -> int:
        return self.state.shape[0]

    @property
    def steps(self) -> int:
        return self.state.shape[1]


@dataclass(frozen=True, eq=False)
class TraceSet:
    """Runs of one FSM in one mission, stacked: per-robot arrays shaped (runs, robots, steps)."""

    fsm: str  # canonical FSM text
    mission: str
    state: npt.NDArray[np.int8]
    next_state: npt.NDArray[np.int8]
    checked: npt.NDArray[np.bool_]
    fired: npt.NDArray[np.int8]
    neighbours: npt.NDArray[np.uint8]
    ground: npt.NDArray[np.uint8]
    scores: npt.NDArray[np.float64]  # (runs,)
    objective: npt.NDArray[np.float64] | None = None  # (runs, steps)
    reward: npt.NDArray[np.float64] | None = None  # (runs, steps)
    credit: npt.NDArray[np.float64] | None = None  # (runs, robots, steps)
    seeds: npt.NDArray[np.int64] | None = None  # (runs,)
    meta: dict = field(default_factory=dict)

    @property
    def runs(self) -> int:
        return self.state.shape[0]

    @property
    def robots(self) -> int:
        return self.state.shape[1]

    @property
    def steps(self) -> int:
        return self.state.shape[2]

    @property
    def mean_score(self) -> float:
        return float(np.mean(self.scores))

    @classmethod
    def from_traces(cls, fsm: str, mission: str, traces: list[Trace], meta: dict | None = None) -> TraceSet:
        """Stack runs; they must share robots and steps. Optional arrays must be all there or all absent."""
        if not traces:
            raise TraceError("no runs to stack")
        shapes = {t.state.shape for t in traces}
        if len(shapes) != 1:
            raise TraceError(f"runs differ in (robots, steps): {sorted(shapes)}")
        arrays = {name: np.stack([getattr(t, name) for t in traces]).astype(dt)
                  for name, dt in _ROBOT_ARRAYS.items()}
        for name in ("objective", "reward", "credit"):
            present = [getattr(t, name) is not None for t in traces]
            if all(present):
                arrays[name] = np.stack([getattr(t, name) for t in traces]).astype(np.float64)
            elif any(present):
                raise TraceError(f"some runs have {name} and some do not")
        seeds = [t.seed for t in traces]
        return cls(fsm=fsm, mission=mission, scores=np.array([t.score for t in traces], dtype=np.float64),
                   seeds=None if None in seeds else np.array(seeds, dtype=np.int64), meta=dict(meta or {}),
                   **arrays)

    def run(self, e: int) -> Trace:
        """Run e as a `Trace` (poses are not kept in a TraceSet)."""
        opt = {name: None if getattr(self, name) is None else getattr(self, name)[e]
               for name in ("objective", "reward", "credit")}
        return Trace(**{name: getattr(self, name)[e] for name in _ROBOT_ARRAYS}, score=float(self.scores[e]),
                     seed=None if self.seeds is None else int(self.seeds[e]), **opt)

    def save(self, path: str | Path) -> None:
        """Write a compressed .npz holding the arrays, the FSM text, mission, seeds and format version."""
        header = {"version": FORMAT_VERSION, "fsm": self.fsm, "mission": self.mission, "meta": self.meta}
        arrays = {f.name: getattr(self, f.name) for f in fields(self)
                  if isinstance(getattr(self, f.name), np.ndarray)}
        with open(path, "wb") as fh:  # a file object: np.savez would append '.npz' to a bare name
            np.savez_compressed(fh, header=np.array(json.dumps(header)), **arrays)

    @classmethod
    def load(cls, path: str | Path, *, fsm: str | None = None, mission: str | None = None) -> TraceSet:
        """Read a file written by `save`; `fsm` / `mission`, if given, must match what it holds."""
        try:
            with np.load(path, allow_pickle=False) as data:
                contents = {key: data[key] for key in data.files}
        except FileNotFoundError:
            raise TraceError(f"{path}: no such file") from None
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
            raise TraceError(f"{path}: not a pfsm trace file ({exc})") from None
        try:
            header = json.loads(str(contents.pop("header")))
        except (KeyError, json.JSONDecodeError):
            raise TraceError(f"{path}: no pfsm header; not a pfsm trace file") from None
        if header.get("version") != FORMAT_VERSION:
            raise TraceError(f"{path}: trace format version {header.get('version')}, "
                             f"this pfsm reads version {FORMAT_VERSION}")
        missing = [name for name in (*_ROBOT_ARRAYS, "scores") if name not in contents]
        if missing:
            raise TraceError(f"{path}: missing arrays {missing}")
        shape = contents["state"].shape
        if len(shape) != 3 or any(contents[name].shape != shape for name in _ROBOT_ARRAYS) \
                or contents["scores"].shape != shape[:1]:
            raise TraceError(f"{path}: arrays have inconsistent shapes")
        if fsm is not None and header["fsm"] != fsm:
            raise TraceError(f"{path}: traces are of FSM {header['fsm']!r}, not {fsm!r}")
        if mission is not None and header["mission"] != mission:
            raise TraceError(f"{path}: traces are of mission {header['mission']!r}, not {mission!r}")
        return cls(fsm=header["fsm"], mission=header["mission"], meta=header.get("meta", {}), **contents)
