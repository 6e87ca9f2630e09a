"""Execution traces: one run (`Trace`) and a stack of runs of one FSM (`TraceSet`), with .npz I/O.

Convention (automode-semantics.md sections 1.3 and 6): at step t a robot is in `state[t]`;
`checked[t]` says whether its conditions were tested (False on entry steps, t = 0 included);
`fired[t]` is the index of the transition that fired (-1: none); `next_state[t]` is the state
after the check (the state of step t+1); `neighbours[t]` and `ground[t]` are the sensor values
the check used. `objective[t]` is o_t and `reward[t] = o_t - o_{t-1}`; `credit[i, t]` is the part
of `reward[t]` earned by robot i, when the mission can tell.
"""

from __future__ import annotations

import gzip
import json
import re
import zipfile
import zlib
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np
import numpy.typing as npt

from sim.errors import FSMError, TraceError
from sim.fsm import FSM, emit_fsm, parse_fsm, target_table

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
    #: (states,): whether the state's behaviour parameter acted at some step (an exploration turn began,
    #: attraction or repulsion met a non-zero RaB vector); None when unknown (an imported run)
    param_used: npt.NDArray[np.bool_] | None = None
    #: (turns, 4): every exploration turn of the run: state, its U(0, 1) draw (the turn lasts
    #: max(int(draw x rwm), 1) ticks), the ticks it lasted in that state, and how it ended (0: the robot
    #: left the state, or the run ended, mid-turn; 1: it ended and the robot left at once, or the run
    #: ended; 2: it ended and the robot stayed); None when unknown
    turns: npt.NDArray[np.float64] | None = None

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
    param_used: npt.NDArray[np.bool_] | None = None  # (runs, states), see `Trace.param_used`
    turns: npt.NDArray[np.float64] | None = None  # (turns, 5): the run's index, then `Trace.turns`'s columns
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
        if all(t.param_used is not None for t in traces):  # else unknown for all: replay falls back to modules
            arrays["param_used"] = np.stack([t.param_used for t in traces]).astype(np.bool_)
        if all(t.turns is not None for t in traces):
            arrays["turns"] = np.concatenate([np.column_stack([np.full(len(t.turns), e), t.turns])
                                              for e, t in enumerate(traces)]).astype(np.float64).reshape(-1, 5)
        seeds = [t.seed for t in traces]
        return cls(fsm=fsm, mission=mission, scores=np.array([t.score for t in traces], dtype=np.float64),
                   seeds=None if None in seeds else np.array(seeds, dtype=np.int64), meta=dict(meta or {}),
                   **arrays)

    def run(self, e: int) -> Trace:
        """Run e as a `Trace` (poses are not kept in a TraceSet)."""
        opt = {name: None if getattr(self, name) is None else getattr(self, name)[e]
               for name in ("objective", "reward", "credit", "param_used")}
        turns = None if self.turns is None else self.turns[self.turns[:, 0] == e, 1:]
        return Trace(**{name: getattr(self, name)[e] for name in _ROBOT_ARRAYS}, score=float(self.scores[e]),
                     seed=None if self.seeds is None else int(self.seeds[e]), turns=turns, **opt)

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
                or contents["scores"].shape != shape[:1] \
                or ("param_used" in contents and contents["param_used"].shape[:1] != shape[:1]) \
                or ("turns" in contents and (contents["turns"].ndim != 2 or contents["turns"].shape[1] != 5)):
            raise TraceError(f"{path}: arrays have inconsistent shapes")
        if fsm is not None and header["fsm"] != fsm:
            raise TraceError(f"{path}: traces are of FSM {header['fsm']!r}, not {fsm!r}")
        if mission is not None and header["mission"] != mission:
            raise TraceError(f"{path}: traces are of mission {header['mission']!r}, not {mission!r}")
        return cls(fsm=header["fsm"], mission=header["mission"], meta=header.get("meta", {}), **contents)


# ---------------------------------------------------------------------------------------------
# AutoMoDe execution histories (automode-semantics.md section 6)

_ROBOT_LINE = re.compile(
    r"--t\s+(\d+)\s+--s(\d+)\s+(\d+)(?:\s+--c(\d+)\s+(\d+)\s+(\d+)\s+(\S+)\s+--a\s+(\d+))?"
    r"\s+--n\s+(\d+)\s+--f\s+(\S+)\Z")
_OBJECTIVE_LINE = re.compile(r"(Obj\s+)?--t\s+(\d+)\s+--o\s+(\S+)\Z")
_SCORE_LINE = re.compile(r"Score (\S+)\Z")
_INFO_SEED = re.compile(r"\[INFO\] Using random seed = (\d+)")
_INFO_LENGTH = re.compile(r"\[INFO\] Total experiment length in clock ticks = (\d+)")
BLACK_MAX = 0.1  # ground reading <= this: black (AutoMoDe's condition classes)
WHITE_MIN = 0.95  # ground reading >= this: white; in between: gray


def ground_class(reading: npt.ArrayLike) -> npt.NDArray[np.uint8]:
    """AutoMoDe's ground class of a reading: 0 black (<= 0.1), 2 white (>= 0.95), else 1 gray."""
    r = np.asarray(reading, dtype=np.float64)
    return np.where(r <= BLACK_MAX, 0, np.where(r >= WHITE_MIN, 2, 1)).astype(np.uint8)


@dataclass
class _RunText:
    """The raw fields of one run of a history file, collected line by line."""

    first_line: int
    seed: int | None = None
    declared_steps: int | None = None
    declared_line: int = 0
    objective_kind: str | None = None  # "cumulative" or "increment"
    objective: list[float] = field(default_factory=list)
    objective_first_line: int = 0
    score: float | None = None
    score_line: int = 0
    blocks: list[list[tuple]] = field(default_factory=list)  # per robot: (line, t, s, b, c, p, n, f)
    block_lines: list[int] = field(default_factory=list)


def _number(text: str, where: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise TraceError(f"{where}: {text!r} is not a number") from None
    if not np.isfinite(value):
        raise TraceError(f"{where}: {text!r} is not a finite number")
    return value


def _read_history_text(source: str | Path) -> tuple[str, str]:
    """(text, name) of a history given as a path (.gz read through gzip) or as the text itself."""
    if isinstance(source, str) and ("\n" in source or source.lstrip().startswith("--")):
        return source, "<text>"
    path = Path(source)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise TraceError(f"{path}: no such file") from None
    except OSError as exc:
        raise TraceError(f"{path}: cannot read ({exc.strerror})") from None
    if raw[:2] == b"\x1f\x8b":
        try:
            raw = gzip.decompress(raw)
        except (OSError, EOFError, zlib.error) as exc:
            raise TraceError(f"{path}: corrupt or truncated gzip file ({exc})") from None
    try:
        return raw.decode("utf-8"), str(path)
    except UnicodeDecodeError as exc:
        raise TraceError(f"{path}: not a text file (byte {exc.start} is not UTF-8)") from None


def load_automode_history(
    source: str | Path, *, mission: str = "foraging", robots: int | None = None, steps: int | None = None,
    allow_partial: bool = False,
) -> TraceSet:
    """Import an AutoMoDe execution history (text, or a path to a .txt / .gz file) as a `TraceSet`.

    Format: automode-semantics.md section 6 (header `--fsm-config ID <fsm>`, ARGoS `[INFO]` lines,
    optional objective lines `--t T --o V` (cumulative) or `Obj --t T --o V` (increments),
    `Score F`, then one block per robot from `--t 0`; several runs per file; CRLF accepted).
    The line at t is written after step t's check, so its `--s<i>` is `next_state[t]`; state[0] is
    the initial state and checked[t] is False at t = 0 and right after a transition. The logged
    condition index is unreliable (logger quirk), so `fired` is the logged index if it leads to the
    logged state, else the first transition that does (counted in `meta["fired_relabelled"]`).
    `robots` / `steps`, if given, are required of every run; unless `allow_partial`, a run shorter
    than the length ARGoS declares (`Total experiment length`) is an error (a truncated file).
    Without objective lines `reward` and `objective` are None. Raises `TraceError` with the line.
    """
    text, name = _read_history_text(source)
    lines = text.splitlines()  # handles CRLF and a missing final newline

    def where(n: int) -> str:
        return f"{name}:{n}"

    first = next((n for n, line in enumerate(lines) if line.strip()), None)
    if first is None:
        raise TraceError(f"{name}: empty history file")
    header = lines[first].strip()
    if not header.startswith("--fsm-config") and not header.startswith("--nstates"):
        raise TraceError(f"{where(first + 1)}: expected the header `--fsm-config <ID> <fsm>`, "
                         f"got {header[:60]!r}")
    try:
        fsm = parse_fsm(header)
    except FSMError as exc:
        raise TraceError(f"{where(first + 1)}: invalid FSM in the header: {exc}") from None

    runs: list[_RunText] = []
    run: _RunText | None = None

    def new_run(n: int) -> _RunText:
        nonlocal run
        run = _RunText(first_line=n)
        runs.append(run)
        return run

    for index in range(first + 1, len(lines)):
        n = index + 1
        line = lines[index].strip()
        if not line:
            continue
        if line.startswith("--t ") and "--s" in line:
            m = _ROBOT_LINE.match(line)
            if m is None:
                raise TraceError(f"{where(n)}: malformed robot line {line[:80]!r} (truncated file?)")
            if run is None or run.score is None:
                raise TraceError(f"{where(n)}: robot line before the run's `Score` line")
            t = int(m[1])
            if t == 0:
                run.blocks.append([])
                run.block_lines.append(n)
            elif not run.blocks:
                raise TraceError(f"{where(n)}: robot block does not start at --t 0")
            else:
                expected = len(run.blocks[-1])
                if t != expected:
                    raise TraceError(f"{where(n)}: step --t {t} where --t {expected} was expected")
            fired = -1 if m[4] is None else int(m[4])
            run.blocks[-1].append((n, int(m[2]), int(m[3]), fired, int(m[9]), m[10]))
            continue
        in_blocks = run is not None and bool(run.blocks)
        if line.startswith("["):  # ARGoS log line
            if run is None or in_blocks:
                new_run(n)
            m_seed, m_len = _INFO_SEED.match(line), _INFO_LENGTH.match(line)
            if m_seed:
                run.seed = int(m_seed[1])
            if m_len:
                run.declared_steps, run.declared_line = int(m_len[1]), n
            continue
        if line.startswith("--fsm-config") or line.startswith("--nstates"):
            try:
                again = parse_fsm(line)
            except FSMError as exc:
                raise TraceError(f"{where(n)}: invalid FSM: {exc}") from None
            if emit_fsm(again) != emit_fsm(fsm):
                raise TraceError(f"{where(n)}: a second, different FSM in the same history file")
            if run is not None and in_blocks:
                run = None
            continue
        m = _OBJECTIVE_LINE.match(line)
        if m is not None:
            if run is None or in_blocks:
                new_run(n)
            if run.score is not None:
                raise TraceError(f"{where(n)}: objective line after the run's `Score` line")
            kind = "increment" if m[1] else "cumulative"
            if run.objective_kind not in (None, kind):
                raise TraceError(f"{where(n)}: {kind} objective line in a run of {run.objective_kind} ones")
            if not run.objective:
                run.objective_first_line = n
            run.objective_kind = kind
            if int(m[2]) != len(run.objective):
                raise TraceError(f"{where(n)}: objective --t {m[2]} where --t {len(run.objective)} "
                                 "was expected")
            run.objective.append(_number(m[3], where(n)))
            continue
        m = _SCORE_LINE.match(line)
        if m is not None:
            if run is None or in_blocks:
                new_run(n)
            if run.score is not None:
                raise TraceError(f"{where(n)}: second `Score` line without robot blocks in between")
            run.score, run.score_line = _number(m[1], where(n)), n
            continue
        raise TraceError(f"{where(n)}: unrecognised line {line[:80]!r}")

    if not runs or not any(r.blocks for r in runs):
        raise TraceError(f"{name}: no robot blocks in the history (truncated file?)")
    converted = [_run_to_trace(r, fsm, where, robots, steps, allow_partial) for r in runs]
    traces = [trace for trace, _ in converted]
    shapes = {t.state.shape for t in traces}
    if len(shapes) != 1:
        detail = ", ".join(f"run at line {r.first_line}: {t.robots} robots x {t.steps} steps"
                           for r, t in zip(runs, traces, strict=True))
        raise TraceError(f"{name}: runs differ in robots or steps ({detail})")
    have_reward = [t.reward is not None for t in traces]
    if any(have_reward) and not all(have_reward):
        missing = [r.first_line for r, t in zip(runs, traces, strict=True) if t.reward is None]
        raise TraceError(f"{name}: some runs have objective lines and some do not "
                         f"(none in the runs starting at lines {missing})")
    meta = {"source": name, "format": "automode-history", "fsm_id": fsm.id,
            "fired_relabelled": int(sum(relabelled for _, relabelled in converted))}
    return TraceSet.from_traces(emit_fsm(fsm), mission, traces, meta=meta)


def _run_to_trace(run: _RunText, fsm: FSM, where, robots: int | None, steps: int | None,
                  allow_partial: bool) -> tuple[Trace, int]:
    """One run's raw lines as a `Trace` in our convention, and how many fired indices were relabelled."""
    if run.score is None:
        raise TraceError(f"{where(run.first_line)}: run without a `Score` line")
    if not run.blocks:
        raise TraceError(f"{where(run.score_line)}: `Score` line without robot blocks (truncated file?)")
    lengths = [len(b) for b in run.blocks]
    T = lengths[0]
    for line, length in zip(run.block_lines, lengths, strict=True):
        if length != T:
            raise TraceError(f"{where(line)}: robot block of {length} steps, but the run's first block "
                             f"(line {run.block_lines[0]}) has {T} (truncated file?)")
    if robots is not None and len(run.blocks) != robots:
        raise TraceError(f"{where(run.first_line)}: run has {len(run.blocks)} robot blocks, expected {robots}")
    if steps is not None and T != steps:
        raise TraceError(f"{where(run.block_lines[0])}: run has {T} steps per robot, expected {steps}")
    if run.declared_steps is not None and T != run.declared_steps and not allow_partial:
        raise TraceError(f"{where(run.block_lines[0])}: run has {T} steps per robot but ARGoS declared "
                         f"{run.declared_steps} (line {run.declared_line}); truncated file? "
                         "(allow_partial=True imports it anyway)")
    if run.objective and len(run.objective) != T:
        raise TraceError(f"{where(run.objective_first_line)}: {len(run.objective)} objective lines for "
                         f"{T} robot steps")
    R = len(run.blocks)
    rows = np.array([row[:5] for block in run.blocks for row in block], dtype=np.int64).reshape(R, T, 5)
    line_no, s_after, behaviour, logged = rows[..., 0], rows[..., 1], rows[..., 2], rows[..., 3]
    neighbours = rows[..., 4]
    readings = [row[5] for block in run.blocks for row in block]
    try:
        ground_reading = np.array(readings, dtype=np.float64).reshape(R, T)
    except ValueError:
        bad = next(k for k, r in enumerate(readings) if not _is_float(r))
        raise TraceError(f"{where(int(line_no.ravel()[bad]))}: ground reading {readings[bad]!r} "
                         "is not a number") from None

    def fail(mask: npt.NDArray[np.bool_], message: str) -> None:
        if mask.any():
            i, t = np.argwhere(mask)[0]
            raise TraceError(f"{where(int(line_no[i, t]))}: {message}")

    S = fsm.n_states
    fail(s_after >= S, f"state out of range for an FSM with {S} states")
    fail(~np.isfinite(ground_reading), "ground reading is not a finite number")
    fail(neighbours > 255, "neighbour count above 255")
    codes = np.array([int(st.behaviour) for st in fsm.states])
    fail(behaviour != codes[np.minimum(s_after, S - 1)], "behaviour code does not match the FSM's state")
    fail(s_after[:, :1] != 0, "robot does not start in the initial state 0")
    state = np.concatenate([s_after[:, :1], s_after[:, :-1]], axis=1)
    entry = np.ones((R, T), dtype=bool)
    entry[:, 1:] = state[:, 1:] != state[:, :-1]
    checked = ~entry
    moved = s_after != state
    fail(entry & moved, "transition on an entry step (nothing is checked there)")
    fail(entry & (logged >= 0), "condition logged on an entry step")
    fail(moved & (logged < 0), "state changed but no fired condition is logged")
    fail(~moved & (logged >= 0), "fired condition logged but the state did not change")
    targets = target_table(fsm)
    fired = np.full((R, T), -1, dtype=np.int64)
    ok = moved & (logged < targets.shape[1])
    fired[ok] = logged[ok]
    leads = np.zeros((R, T), dtype=bool)
    leads[ok] = targets[state[ok], logged[ok]] == s_after[ok]
    relabel = moved & ~leads
    if relabel.any():
        match = targets[state[relabel]] == s_after[relabel][:, None]  # (k, MAX_TRANSITIONS)
        bad = ~match.any(axis=1)
        if bad.any():
            i, t = np.argwhere(relabel)[np.argmax(bad)]
            raise TraceError(f"{where(int(line_no[i, t]))}: no transition of state {state[i, t]} leads to "
                             f"state {s_after[i, t]}")
        fired[relabel] = np.argmax(match, axis=1)
    objective = reward = None
    if run.objective:
        values = np.array(run.objective, dtype=np.float64)
        if run.objective_kind == "cumulative":
            objective, reward = values, np.diff(values, prepend=0.0)
        else:
            objective, reward = np.cumsum(values), values
        if abs(objective[-1] - run.score) > 1e-6 + 1e-4 * abs(run.score):
            raise TraceError(f"{where(run.score_line)}: Score {run.score:g} but the objective lines end at "
                             f"{objective[-1]:g}")
    return Trace(state=state.astype(np.int8), next_state=s_after.astype(np.int8), checked=checked,
                 fired=fired.astype(np.int8), neighbours=neighbours.astype(np.uint8),
                 ground=ground_class(ground_reading), score=run.score, objective=objective, reward=reward,
                 seed=run.seed), int(relabel.sum())


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def load_traces(path: str | Path, *, mission: str | None = None, **options) -> TraceSet:
    """Read traces from a pfsm .npz file or an AutoMoDe history (.txt, .gz, anything else: text)."""
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            magic = fh.read(4)
    except FileNotFoundError:
        raise TraceError(f"{p}: no such file") from None
    except OSError as exc:
        raise TraceError(f"{p}: cannot read ({exc.strerror})") from None
    if p.suffix == ".npz" or magic[:2] == b"PK":
        if options:
            raise TraceError(f"{p}: options {sorted(options)} apply to AutoMoDe histories only")
        return TraceSet.load(p, mission=mission)
    return load_automode_history(p, mission=mission or "foraging", **options)
