"""One simulation run as a rerun recording: arena, robots by FSM state, state timelines, FSM graph, objective.

Everything that changes per step is sent column-wise (`send_columns`, a few calls per run, never
one call per robot per step) on two timelines: the control step (sequence) and the simulated
time (duration, `dt` per step; a step's row holds the poses and objective at the end of it).
Entity paths (under `prefix`, default `run`):

    {prefix}                      AnnotationContext: class id k = state k, "s<k> <behaviour>", its colour
    {prefix}/arena                mirror transform (+y up), floor image, walls, light (static)
    {prefix}/arena/robots         Points2D per step, class id = FSM state
    {prefix}/arena/headings       Arrows2D per step (heading), class id = FSM state
    {prefix}/fsm                  GraphNodes per step (label: robots in each state) + GraphEdges (static)
    {prefix}/state_timeline/rNN   StateChange lanes, one per robot (rows where its state changed)
    {prefix}/robot_state          Scalars per step: the state index of every robot (one series each)
    {prefix}/plots/objective      Scalars o_t;   {prefix}/plots/reward: Scalars r_t
    {prefix}/plots/state_counts   Scalars per step: robots in each state (one series per state)
    {prefix}/description          TextDocument: FSM, mission, seed, score
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from sim.fsm import FSM, Behaviour, Condition, emit_fsm, parse_fsm
from sim.missions.base import Arena, Mission
from sim.trace import Trace
from viz.arena import arena_of, describe_arena, log_arena

if TYPE_CHECKING:
    import rerun as rr

DT = 0.1  # seconds per control step
ROBOT_RADIUS = 0.035  # e-puck body radius (m)
HEADING_LENGTH = 0.07
STATE_COLOURS = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
                 (23, 190, 207), (227, 119, 194), (188, 189, 34))
TRANSITION_COLOUR = (150, 150, 150)
_CONDITION_TEXT = {
    Condition.BLACK_FLOOR: "black floor", Condition.GRAY_FLOOR: "gray floor", Condition.WHITE_FLOOR: "white floor",
    Condition.NEIGHBOURS_COUNT: "neighbours", Condition.INVERTED_NEIGHBOURS_COUNT: "inv. neighbours",
    Condition.FIXED_PROBABILITY: "fixed prob.",
}


@dataclass(frozen=True)
class Timelines:
    """Names of the timelines a run is logged on: its step and simulated-time timelines, and
    optionally one more step timeline shared with other runs (so they play side by side)."""

    step: str = "step"
    time: str = "sim_time"
    shared_step: str | None = None

    def columns(self, steps: npt.NDArray[np.int64], dt: float) -> list[Any]:
        """The index columns of rows at control steps `steps`."""
        import rerun as rr

        index = [rr.TimeColumn(self.step, sequence=steps),
                 rr.TimeColumn(self.time, duration=((steps + 1) * round(dt * 1e9)).astype("timedelta64[ns]"))]
        if self.shared_step is not None:
            index.append(rr.TimeColumn(self.shared_step, sequence=steps))
        return index


def state_colour(k: int) -> tuple[int, int, int]:
    """Display colour of state k (also used in the graph and the plots, so they match)."""
    return STATE_COLOURS[k % len(STATE_COLOURS)]


def behaviour_name(b: Behaviour) -> str:
    return b.name.lower().replace("_", "-")


def state_labels(fsm: FSM) -> list[str]:
    """Short state names, e.g. "s1 exploration"."""
    return [f"s{k} {behaviour_name(s.behaviour)}" for k, s in enumerate(fsm.states)]


def transition_label(fsm: FSM, i: int, j: int) -> str:
    """What transition j of state i tests, e.g. "black floor b=0.3" or "neighbours x=3 e=1.5"."""
    tr = fsm.states[i].transitions[j]
    if tr.w is None:
        return f"{_CONDITION_TEXT[tr.condition]} β={tr.p:.3g}"
    return f"{_CONDITION_TEXT[tr.condition]} ξ={tr.p:.3g} η={tr.w:.3g}"


def _as_fsm(fsm: FSM | str) -> FSM:
    return parse_fsm(fsm, max_states=None) if isinstance(fsm, str) else fsm


def log_state_context(rec: rr.RecordingStream, path: str, fsm: FSM) -> None:
    """AnnotationContext at `path` (static): class id k is state k, with its label and colour."""
    import rerun as rr

    rec.log(path, rr.AnnotationContext([rr.AnnotationInfo(id=k, label=label, color=state_colour(k))
                                        for k, label in enumerate(state_labels(fsm))]), static=True)


def graph_layout(fsm: FSM) -> tuple[list[str], list[tuple[float, float]], list[str], list[tuple[str, str]]]:
    """FSM graph: node ids, positions, transition-node labels and directed edges.

    States sit on a circle, s0 on top. Each transition gets a small node labelled with its
    condition, 40 % of the way from its source to its target and offset to the side (further for
    each earlier transition to the same target), so transitions between the same states, in either
    direction, and across the circle stay apart. Edges: state -> transition node -> target.
    """
    S = fsm.n_states
    radius = 230.0 if S > 1 else 0.0
    angles = [-math.pi / 2 + 2 * math.pi * k / S for k in range(S)]  # s0 on top (graph views are y-down)
    pos = [(radius * math.cos(a), radius * math.sin(a)) for a in angles]
    ids = [f"s{k}" for k in range(S)]
    positions = list(pos)
    labels: list[str] = []
    edges: list[tuple[str, str]] = []
    for i, state in enumerate(fsm.states):
        for j, tr in enumerate(state.transitions):
            (ax, ay), (bx, by) = pos[i], pos[tr.target]
            dx, dy = bx - ax, by - ay
            norm = math.hypot(dx, dy) or 1.0
            same = sum(1 for t in state.transitions[:j] if t.target == tr.target)
            offset = 45.0 + 45.0 * same
            positions.append((ax + 0.4 * dx - dy / norm * offset, ay + 0.4 * dy + dx / norm * offset))
            node = f"s{i}:t{j}"
            ids.append(node)
            labels.append(transition_label(fsm, i, j))
            edges += [(f"s{i}", node), (node, f"s{tr.target}")]
    return ids, positions, labels, edges


def _counts(state: npt.NDArray[np.integer], n_states: int) -> npt.NDArray[np.int64]:
    """(steps, states): robots in each state at each step."""
    R, T = state.shape
    flat = (state.astype(np.int64) + n_states * np.arange(T)[None, :]).ravel()
    return np.bincount(flat, minlength=n_states * T).reshape(T, n_states)


def _description(fsm: FSM, arena: Arena, mission_name: str | None, trace: Trace, score: float | None,
                 extra: str | None) -> str:
    rows = []
    for k, s in enumerate(fsm.states):
        param = "" if s.param is None else f"{s.param:g}"
        trans = "; ".join(f"→ s{tr.target}: {transition_label(fsm, k, j)}" for j, tr in enumerate(s.transitions))
        rows.append(f"| s{k} | {behaviour_name(s.behaviour)} | {param} | {trans or '-'} |")
    lines = [
        f"**FSM** `{emit_fsm(fsm, with_id=False)}`", "",
        f"mission **{mission_name or '?'}**, {trace.robots} robots, {trace.steps} steps"
        + (f", seed {trace.seed}" if trace.seed is not None else "")
        + (f", score **{score:.6g}**" if score is not None else ""), "",
        "| state | behaviour | parameter | transitions |", "|---|---|---|---|", *rows, "",
        f"arena: {describe_arena(arena)}",
    ]
    if extra:
        lines += ["", extra]
    return "\n".join(lines)


def record_run(
    rec: rr.RecordingStream, fsm: FSM | str, mission: str | Mission | Arena, run: Any, *,
    prefix: str = "run", timelines: Timelines | None = None, dt: float = DT, note: str | None = None,
) -> None:
    """Log one run (a `RunResult` or a `Trace`) of `fsm` in `mission` under `prefix`.

    Robots are drawn only when the trace has poses (`simulate(..., record_poses=True)`); the
    objective and reward when the run has them. `note` is appended to the description.
    """
    import rerun as rr

    timelines = timelines or Timelines()
    fsm = _as_fsm(fsm)
    trace: Trace = getattr(run, "trace", run)
    arena = arena_of(mission)
    mission_name = mission if isinstance(mission, str) else getattr(mission, "name", None)
    objective = getattr(run, "objective", None)
    objective = trace.objective if objective is None else objective
    reward = getattr(run, "reward", None)
    reward = trace.reward if reward is None else reward
    score = getattr(run, "score", None)
    R, T, S = trace.robots, trace.steps, fsm.n_states
    state = np.asarray(trace.state)
    if state.size and (state.min() < 0 or state.max() >= S):
        raise ValueError(f"trace has states outside 0..{S - 1}: not a run of this FSM")

    steps = np.arange(T, dtype=np.int64)
    index = timelines.columns(steps, dt)
    labels = state_labels(fsm)
    colours = [state_colour(k) for k in range(S)]

    log_state_context(rec, prefix, fsm)
    log_arena(rec, f"{prefix}/arena", arena)
    rec.log(f"{prefix}/description", rr.TextDocument(_description(fsm, arena, mission_name, trace, score, note),
                                                      media_type="text/markdown"), static=True)

    class_ids = state.T.reshape(-1)  # (steps * robots,), step-major
    if trace.poses is not None:
        poses = np.asarray(trace.poses, dtype=np.float32)
        if poses.shape != (T, R, 3):
            raise ValueError(f"poses are shaped {poses.shape}, expected (steps, robots, 3) = {(T, R, 3)}")
        xy = poses[:, :, :2].reshape(-1, 2)
        heading = poses[:, :, 2].reshape(-1)
        vectors = np.stack([np.cos(heading), np.sin(heading)], axis=1) * HEADING_LENGTH
        rec.log(f"{prefix}/arena/robots", rr.Points2D.from_fields(radii=[ROBOT_RADIUS], draw_order=30.0,
                                                                        show_labels=False), static=True)
        rec.send_columns(f"{prefix}/arena/robots", index,
                         rr.Points2D.columns(positions=xy, class_ids=class_ids).partition([R] * T))
        rec.log(f"{prefix}/arena/headings", rr.Arrows2D.from_fields(radii=[0.006], draw_order=31.0,
                                                                          show_labels=False), static=True)
        rec.send_columns(f"{prefix}/arena/headings", index,
                         rr.Arrows2D.columns(origins=xy, vectors=vectors, class_ids=class_ids).partition([R] * T))

    # FSM graph: state nodes labelled with their robot counts at each step, transition nodes fixed.
    counts = _counts(state, S)
    ids, positions, tlabels, edges = graph_layout(fsm)
    n_nodes = len(ids)
    node_labels = np.empty((T, n_nodes), dtype=object)
    for k in range(S):
        node_labels[:, k] = [f"{labels[k]}: {c}" for c in counts[:, k]]
    node_labels[:, S:] = tlabels
    radii = np.empty((T, n_nodes), dtype=np.float32)
    radii[:, :S] = 12.0 + 28.0 * np.sqrt(counts / max(R, 1))
    radii[:, S:] = 4.0
    node_colours = np.array(colours + [TRANSITION_COLOUR] * (n_nodes - S), dtype=np.uint8)
    rec.send_columns(f"{prefix}/fsm", index, rr.GraphNodes.columns(
        node_ids=np.tile(np.array(ids, dtype=object), T), labels=node_labels.reshape(-1), radii=radii.reshape(-1),
        positions=np.tile(np.array(positions, dtype=np.float32), (T, 1)), colors=np.tile(node_colours, (T, 1)),
    ).partition([n_nodes] * T))
    if edges:
        rec.log(f"{prefix}/fsm", rr.GraphEdges(edges, graph_type="directed"), static=True)

    # Per-robot state: lanes (rows only where the state changed) and one scalar series per robot.
    config = rr.StateConfiguration(values=labels, colors=colours)
    for i in range(R):
        changed = np.flatnonzero(np.r_[True, state[i, 1:] != state[i, :-1]])
        path = f"{prefix}/state_timeline/r{i:02d}"
        rec.log(path, config, static=True)
        rec.send_columns(path, timelines.columns(changed, dt),
                         rr.StateChange.columns(state=np.array(labels, dtype=object)[state[i, changed]]))
    rec.log(f"{prefix}/robot_state", rr.SeriesLines(names=[f"r{i:02d}" for i in range(R)]), static=True)
    rec.send_columns(f"{prefix}/robot_state", index,
                     rr.Scalars.columns(scalars=class_ids.astype(np.float64)).partition([R] * T))
    rec.log(f"{prefix}/plots/state_counts", rr.SeriesLines(names=labels, colors=colours), static=True)
    rec.send_columns(f"{prefix}/plots/state_counts", index,
                     rr.Scalars.columns(scalars=counts.reshape(-1).astype(np.float64)).partition([S] * T))
    for name, values, colour in (("objective", objective, (230, 230, 230)), ("reward", reward, (240, 170, 60))):
        if values is None:
            continue
        rec.log(f"{prefix}/plots/{name}", rr.SeriesLines(names=[name], colors=[colour]), static=True)
        rec.send_columns(f"{prefix}/plots/{name}", index,
                         rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)))


def record_simulations(
    rec: rr.RecordingStream, fsm: FSM | str, mission: str | Mission, seeds: list[int], *, steps: int, robots: int,
    scores: list[float] | None = None, simulate: Any = None,
) -> list[Any]:
    """Simulate `fsm` once per seed with poses and record each run (one: under `run`; several: `runs/<k>`).

    The runs are simulated again here (the simulator's batch runner keeps no poses); `scores`, when
    given, are the scores those seeds already gave, and a replay that differs raises RuntimeError
    (recording must never change results). Sends the matching blueprint; returns the RunResults.
    """
    from viz.blueprints import run_blueprint, runs_blueprint

    if simulate is None:
        from sim import simulate
    name = mission if isinstance(mission, str) else mission.name
    prefixes = ["run"] if len(seeds) == 1 else [f"runs/{k}" for k in range(len(seeds))]
    rec.send_blueprint(run_blueprint() if len(seeds) == 1 else runs_blueprint(prefixes))
    results = []
    for k, (seed, prefix) in enumerate(zip(seeds, prefixes, strict=True)):
        run = simulate(fsm, name, seed, steps=steps, robots=robots, record_poses=True)
        if scores is not None and run.score != scores[k]:
            raise RuntimeError(f"run {k} (seed {seed}) scored {run.score} when simulated with poses but "
                               f"{scores[k]} without: the simulator is not deterministic")
        record_run(rec, fsm, mission, run, prefix=prefix, note=f"run {k} of {len(seeds)} recorded (seed {seed})")
        results.append(run)
    return results
