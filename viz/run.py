"""One simulation run as a rerun recording: arena, robots by FSM state, state timelines, FSM graph, objective.

Everything that changes per step is sent column-wise (`send_columns`, a few calls per run, never
one call per robot per step) on two timelines: the control step (sequence) and the simulated
time (duration, `dt` per step; a step's row holds the poses and objective at the end of it).
Entity paths (under `prefix`, default `run`):

    {prefix}                      AnnotationContext: class id k = state k, label "s<k>" (drawn on each robot), colour
    {prefix}/arena                mirror transform (+y up), floor image, walls, light (static)
    {prefix}/arena/legend         Points2D (static): one labelled dot per state, under the arena
    {prefix}/arena/robots         Points2D per step, class id = FSM state
    {prefix}/arena/headings       Arrows2D per step (heading), class id = FSM state
    {prefix}/fsm                  GraphNodes: labels per step (states: "s1 exploration: 7" over a dot per
                                  robot; conditions), ids, positions (laid out once, `graph_layout`), colours
                                  and GraphEdges static
    {prefix}/robot_states/r01..   StateChange: one lane per robot (an entity each, named "r01".."r20"), its
                                  majority state per window of 1 % of the run
    {prefix}/plots/objective      Scalars o_t;   {prefix}/plots/reward: Scalars r_t (both max-aggregated)
    {prefix}/plots/state_counts   Scalars per step: robots in each state (one series per state)
    {prefix}/summary/{objective,reward}  BarChart (static), only with snapshot timelines (a search's replays):
                                  the objective at the end of each 1 % of the run, the reward summed over it
    {prefix}/description          TextDocument: FSM, mission, seed, score
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from sim.fsm import FSM, emit_fsm
from sim.missions.base import Arena, Mission
from sim.trace import Trace
from viz.arena import arena_of, describe_arena, legend_positions, log_arena
from viz.blueprints import run_blueprint, runs_blueprint
from viz.graph_layout import (
    as_fsm,
    behaviour_name,
    graph_layout,
    state_label,
    state_labels,
    transition_label,
)

if TYPE_CHECKING:
    import rerun as rr

DT = 0.1  # seconds per control step
ROBOT_RADIUS = 0.035  # e-puck body radius (m)
HEADING_LENGTH = 0.07
STATE_COLOURS = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
                 (23, 190, 207), (227, 119, 194), (188, 189, 34))
TRANSITION_COLOUR = (170, 170, 170)
HEADING_COLOUR = (235, 235, 235)
LANE_WINDOWS = 100  # robot-state lanes show the majority state in each of (about) this many windows


@dataclass(frozen=True)
class Timelines:
    """Names of the timelines a run is logged on: its step and simulated-time timelines, optionally
    one more step timeline shared with other runs (so they play side by side), and optionally other
    timelines (a search's) on which the run's last step is shown: robots and FSM graph."""

    step: str = "step"
    time: str = "sim_time"
    shared_step: str | None = None
    snapshot: tuple[tuple[str, int], ...] = ()  # (timeline, sequence): where the last step is shown once more

    def snapshot_columns(self) -> list[Any]:
        import rerun as rr

        return [rr.TimeColumn(name, sequence=[value]) for name, value in self.snapshot]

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


def log_state_context(rec: rr.RecordingStream, path: str, fsm: FSM) -> None:
    """AnnotationContext at `path` (static): class id k is state k, labelled "s<k>", in its colour.

    The label is what the arena draws on each robot, so that two states with the same behaviour (same
    look but for the colour) differ by their index too; the legend beside it names the behaviour."""
    import rerun as rr

    rec.log(path, rr.AnnotationContext([rr.AnnotationInfo(id=k, label=f"s{k}", color=state_colour(k))
                                        for k in range(fsm.n_states)]), static=True)


def robot_name(r: int) -> str:
    """Short name of robot r (0-based), "r01".."r20": its lane's name; AutoMoDe numbers the e-pucks 1..N too."""
    return f"r{r + 1:02d}"


def segments(state: npt.NDArray[np.integer], n_states: int, window: int) -> list[tuple[npt.NDArray[np.int64],
                                                                                        npt.NDArray[np.int64]]]:
    """Each robot's state per window of `window` steps: the state it spent most of that window in.

    Returns, per robot, (starts, states): the first step of every window where its majority state
    changed (and 0), and the majority state from there on. A robot flipping between two states every
    step reads as the one it is in more; the per-step states are in the arena and the counts.
    """
    R, T = state.shape
    n = -(-T // window)
    padded = np.full((R, n * window), -1, dtype=np.int64)
    padded[:, :T] = state
    windows = padded.reshape(R, n, window)
    votes = np.stack([(windows == k).sum(axis=2) for k in range(n_states)], axis=2)  # (R, n, states)
    major = votes.argmax(axis=2)  # (R, n); ties go to the lower state
    out = []
    for lane in major:
        keep = np.flatnonzero(np.r_[True, lane[1:] != lane[:-1]])
        out.append((keep * window, lane[keep]))
    return out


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
    fsm = as_fsm(fsm)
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

    last = timelines.snapshot_columns()

    def send(path: str, n: int, columns: Any) -> None:
        """Rows of `n` instances per step; the last step once more on the snapshot timelines."""
        rec.send_columns(path, index, columns(slice(None)).partition([n] * T))
        if last:
            rec.send_columns(path, last, columns(slice((T - 1) * n, T * n)).partition([n]))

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
        send(f"{prefix}/arena/robots", R, lambda k: rr.Points2D.columns(positions=xy[k], class_ids=class_ids[k]))
        # the headings carry the labels ("s<k>", from the context): a label takes its instance's colour, and
        # light grey reads on the label's dark box where blue or green would not (the robot keeps its colour)
        rec.log(f"{prefix}/arena/headings", rr.Arrows2D.from_fields(radii=[0.006], draw_order=31.0,
                                                                          colors=[HEADING_COLOUR], show_labels=True),
                static=True)
        send(f"{prefix}/arena/headings", R,
             lambda k: rr.Arrows2D.columns(origins=xy[k], vectors=vectors[k], class_ids=class_ids[k]))
    rec.log(f"{prefix}/arena/legend", rr.Points2D(legend_positions(arena, S), class_ids=list(range(S)),
                                                  labels=labels, radii=[ROBOT_RADIUS], show_labels=True,
                                                  draw_order=30.0), static=True)

    # FSM graph, laid out once: states (with their robot counts) and conditions as labelled nodes
    # (the viewer draws a node with a label as a text box, whatever its radius: so the label grows)
    counts = _counts(state, S)
    layout = graph_layout(fsm)
    n_nodes = len(layout.ids)
    node_labels = np.empty((T, n_nodes), dtype=object)
    for k in range(S):
        node_labels[:, k] = [state_label(layout.labels[k], c, R) for c in counts[:, k]]
    node_labels[:, S:] = layout.labels[S:]
    rec.log(f"{prefix}/fsm", rr.GraphNodes(layout.ids, positions=layout.positions, show_labels=True,
                                           colors=colours + [TRANSITION_COLOUR] * (n_nodes - S)), static=True)
    send(f"{prefix}/fsm", n_nodes, lambda k: rr.GraphNodes.columns(labels=node_labels.reshape(-1)[k]))
    if layout.edges:
        rec.log(f"{prefix}/fsm", rr.GraphEdges(layout.edges, graph_type="directed"), static=True)

    # Robot states as lanes, one entity per robot (the viewer names a lane by its entity path only, so
    # "…/robot_states/r01" is how a lane gets a name): its majority state per window of 1 % of the run,
    # logged where it changes. Segments show just "s<k>" (they are narrow; the colours name the behaviour).
    window = max(1, T // LANE_WINDOWS)
    values = np.array(labels, dtype=object)
    for r, (starts, major) in enumerate(segments(state, S, window)):
        lane = f"{prefix}/robot_states/{robot_name(r)}"
        rec.log(lane, rr.StateConfiguration(values=labels, labels=[f"s{k}" for k in range(S)], colors=colours),
                static=True)
        rec.send_columns(lane, timelines.columns(starts, dt), rr.StateChange.columns(state=values[major]))

    rec.log(f"{prefix}/plots/state_counts", rr.SeriesLines(names=labels, colors=colours), static=True)
    rec.send_columns(f"{prefix}/plots/state_counts", index,
                     rr.Scalars.columns(scalars=counts.reshape(-1).astype(np.float64)).partition([S] * T))
    for name, values, colour in (("objective", objective, (230, 230, 230)), ("reward", reward, (240, 170, 60))):
        if values is None:
            continue
        # max: a reward of 1 among 0s stays 1 when many steps share a pixel (the default averages it away)
        rec.log(f"{prefix}/plots/{name}", rr.SeriesLines(names=[name], colors=[colour], aggregation_policy="max"),
                static=True)
        rec.send_columns(f"{prefix}/plots/{name}", index,
                         rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)))
        if last:  # a time series has nothing to draw on the snapshot timelines: the whole run as bars, static
            bars, starts = run_summary(np.asarray(values, dtype=np.float64), window, cumulative=name == "objective")
            rec.log(f"{prefix}/summary/{name}", rr.BarChart(bars, color=colour, abscissa=starts.astype(np.float64),
                                                            widths=[float(window)] * len(bars)), static=True)


def run_summary(values: npt.NDArray[np.float64], window: int, *, cumulative: bool) -> tuple[npt.NDArray[np.float64],
                                                                                          npt.NDArray[np.int64]]:
    """A per-step series cut into windows of `window` steps: (bar heights, first step of each window).
    A cumulative series (the objective) keeps its value at each window's last step; a per-step one (the
    reward) is summed over the window, so no step's reward is lost."""
    starts = np.arange(0, len(values), window, dtype=np.int64)
    if cumulative:
        return values[np.minimum(starts + window, len(values)) - 1], starts
    return np.add.reduceat(values, starts), starts


def record_simulations(
    rec: rr.RecordingStream, fsm: FSM | str, mission: str | Mission, seeds: list[int], *, steps: int, robots: int,
    scores: list[float] | None = None, simulate: Any = None,
) -> list[Any]:
    """Simulate `fsm` once per seed with poses and record each run (one: under `run`; several: `runs/<k>`).

    The runs are simulated again here (the simulator's batch runner keeps no poses); `scores`, when
    given, are the scores those seeds already gave, and a replay that differs raises RuntimeError
    (recording must never change results). Sends the matching blueprint; returns the RunResults.
    """
    if simulate is None:
        from sim import simulate
    name = mission if isinstance(mission, str) else mission.name
    prefixes = ["run"] if len(seeds) == 1 else [f"runs/{k}" for k in range(len(seeds))]
    rec.send_blueprint(run_blueprint(fsm=fsm, mission=mission) if len(seeds) == 1 else
                       runs_blueprint(prefixes, fsm=fsm, mission=mission))
    results = []
    for k, (seed, prefix) in enumerate(zip(seeds, prefixes, strict=True)):
        run = simulate(fsm, name, seed, steps=steps, robots=robots, record_poses=True)
        if scores is not None and run.score != scores[k]:
            raise RuntimeError(f"run {k} (seed {seed}) scored {run.score} when simulated with poses but "
                               f"{scores[k]} without: the simulator is not deterministic")
        record_run(rec, fsm, mission, run, prefix=prefix, note=f"run {k} of {len(seeds)} recorded (seed {seed})")
        results.append(run)
    return results
