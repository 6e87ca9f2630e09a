"""viz: a run's recording read back with rerun's reader, verified by the rerun CLI; sinks; worker processes."""

from __future__ import annotations

import multiprocessing
import subprocess
import sys
import uuid
from concurrent.futures import ProcessPoolExecutor
from datetime import timedelta
from pathlib import Path

import numpy as np
import pytest

from sim.fsm import parse_fsm
from sim.missions import get_mission
from sim.trace import Trace
from tests.rrd_reader import load_rrd
from viz import close_recording, open_recording, record_run, run_blueprint, state_labels
from viz.arena import OUTSIDE_COLOUR, floor_image
from viz.graph_layout import graph_layout

FSM3 = ("--nstates 3 --s0 0 --rwm0 5 --n0 2 --n0x0 0 --c0x0 5 --p0x0 0.25 --n0x1 1 --c0x1 0 --p0x1 0.5 "
        "--s1 1 --n1 1 --n1x0 0 --c1x0 3 --p1x0 2 --w1x0 1.5 --s2 2 --n2 1 --n2x0 0 --c2x0 5 --p2x0 0.1")
R, T = 5, 40


def hand_trace(seed: int = 0, poses: bool = True) -> Trace:
    """A made-up run of FSM3: states follow a fixed pattern, poses a random walk."""
    rng = np.random.default_rng(seed)
    state = ((np.arange(T)[None, :] // (3 + np.arange(R)[:, None])) % 3).astype(np.int8)
    nxt = np.concatenate([state[:, 1:], state[:, -1:]], axis=1)
    objective = np.cumsum(rng.random(T) < 0.2).astype(np.float64)
    xy = np.cumsum(rng.normal(0, 0.01, (T, R, 2)), axis=0)
    theta = rng.uniform(-np.pi, np.pi, (T, R, 1))
    return Trace(state=state, next_state=nxt.astype(np.int8), checked=np.ones((R, T), bool),
                 fired=np.full((R, T), -1, np.int8), neighbours=np.zeros((R, T), np.uint8),
                 ground=np.full((R, T), 1, np.uint8), score=float(objective[-1]), objective=objective,
                 reward=np.diff(objective, prepend=0.0),
                 poses=np.concatenate([xy, theta], axis=2).astype(np.float32) if poses else None, seed=seed)


def overlapping(boxes: list[tuple[float, float, float, float]]) -> list[tuple[int, int]]:
    """Pairs of (x0, y0, x1, y1) boxes that overlap."""
    return [(a, b) for a in range(len(boxes)) for b in range(a + 1, len(boxes))
            if boxes[a][0] < boxes[b][2] and boxes[b][0] < boxes[a][2] and boxes[a][1] < boxes[b][3]
            and boxes[b][1] < boxes[a][3]]


def rerun_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rerun", *args], capture_output=True, text=True, timeout=60)


def write_run(path: Path, trace: Trace, recording_id: str | None = None, mission: str = "foraging") -> str:
    rec = open_recording(path, recording_id=recording_id)
    rec.send_blueprint(run_blueprint())
    record_run(rec, FSM3, mission, trace)
    rid = rec.get_recording_id()
    close_recording(rec)
    return rid


def test_run_recording_reads_back_with_entities_rows_and_state_ids(tmp_path):
    trace = hand_trace()
    rid = str(uuid.uuid4())
    assert write_run(tmp_path / "run.rrd", trace, rid) == rid
    rrd = load_rrd(tmp_path / "run.rrd")
    assert rrd.recording_ids == [rid] and rrd.application_ids == ["pfsm"] and rrd.blueprints >= 1

    labels = state_labels(parse_fsm(FSM3))
    assert labels == ["s0 exploration", "s1 stop", "s2 phototaxis"]
    context = rrd["run"].static["AnnotationContext:context"][0]
    # the context's label is the state index, drawn on each robot (two states of one behaviour differ by it)
    assert [(c["class_id"], c["class_description"]["info"]["label"]) for c in context] == [(0, "s0"), (1, "s1"),
                                                                                          (2, "s2")]
    headings = rrd["run/arena/headings"].static  # "s<k>" drawn by each robot's heading, in a colour that reads
    assert headings["Arrows2D:show_labels"] == [True] and headings["Arrows2D:colors"] == [0xEBEBEBFF]

    robots = rrd["run/arena/robots"]
    assert robots.rows == {"step": T, "sim_time": T}
    assert robots.times["step"] == list(range(T))
    assert robots.times["sim_time"] == [timedelta(seconds=round(0.1 * (t + 1), 1)) for t in range(T)]
    assert np.array_equal(np.array(robots.columns["Points2D:class_ids"]), trace.state.T)  # state id per robot
    assert np.allclose(np.array(robots.columns["Points2D:positions"]), trace.poses[:, :, :2])
    assert rrd["run/arena/headings"].rows["step"] == T

    for name in ("objective", "reward"):
        plot = rrd[f"run/plots/{name}"]
        assert plot.rows["step"] == T
        assert np.allclose(np.ravel(plot.columns["Scalars:scalars"]), getattr(trace, name))
    counts = np.array(rrd["run/plots/state_counts"].columns["Scalars:scalars"])
    assert counts.shape == (T, 3) and (counts.sum(axis=1) == R).all()

    graph = rrd["run/fsm"]
    assert graph.rows["step"] == T
    first = graph.columns["GraphNodes:labels"][0][:3]  # name and count over a dot per robot: grows with it
    counts0 = [int((trace.state[:, 0] == k).sum()) for k in range(3)]
    assert first == [f"{labels[k]}: {c}\n" + "•" * c for k, c in enumerate(counts0)]
    edges = graph.static["GraphEdges:edges"]
    assert {"first": "s0", "second": "s0:t0"} in edges and {"first": "s0:t1", "second": "s2"} in edges
    assert graph.static["GraphNodes:show_labels"] == [True]

    # a lane per robot, an entity each, named r01..; a row where its own majority state changes
    from viz.run import segments

    window = max(1, T // 100)
    for r, (starts, major) in enumerate(segments(trace.state, 3, window)):
        lane = rrd[f"run/robot_states/r{r + 1:02d}"]
        assert lane.times["step"] == starts.tolist() and lane.times["step"][0] == 0
        assert [row[0] for row in lane.columns["StateChange:state"]] == [labels[k] for k in major]
        assert (major[1:] != major[:-1]).all()  # segments: a row only where the state changes
    assert f"/run/robot_states/r{R + 1:02d}" not in rrd.entities

    arena = rrd["run/arena"]
    assert arena.static["Transform3D:scale"] == [[1.0, -1.0, 1.0]]  # drawn with +y up
    assert len(rrd["run/arena/walls"].static["LineStrips2D:strips"]) == 12
    assert "light" in rrd["run/arena/light"].static["Points2D:labels"][0]
    assert "score" in rrd["run/description"].static["TextDocument:text"][0]


def test_rerun_cli_verifies_the_file(tmp_path):
    write_run(tmp_path / "run.rrd", hand_trace())
    done = rerun_cli("rrd", "verify", str(tmp_path / "run.rrd"))
    assert done.returncode == 0, done.stderr
    assert "verified without error" in done.stdout + done.stderr


def test_run_without_poses_has_no_robots_but_everything_else(tmp_path):
    write_run(tmp_path / "run.rrd", hand_trace(poses=False), mission="aggregation")
    rrd = load_rrd(tmp_path / "run.rrd")
    assert "/run/arena/robots" not in rrd.entities
    assert rrd["run/fsm"].rows["step"] == T and rrd["run/plots/objective"].rows["step"] == T
    assert "/run/arena/light" not in rrd.entities  # aggregation has no light


def test_a_trace_of_another_fsm_is_rejected(tmp_path):
    rec = open_recording(tmp_path / "x.rrd")
    try:
        with pytest.raises(ValueError, match="states outside"):
            record_run(rec, "--nstates 1 --s0 1", "foraging", hand_trace())
    finally:
        close_recording(rec)


def test_floor_image_paints_patches_and_is_transparent_outside_the_walls():
    arena = get_mission("foraging").arena
    image, x0, y0 = floor_image(arena, resolution=0.01)

    def pixel(x: float, y: float) -> np.ndarray:
        return image[int((y - y0) / 0.01), int((x - x0) / 0.01)]

    assert tuple(pixel(0.75, 0.0)) == (35, 35, 35, 255)  # food: black
    assert tuple(pixel(0.0, -0.9)) == (235, 235, 235, 255)  # nest: white
    assert tuple(pixel(0.0, 0.5)) == (135, 135, 135, 255)  # gray floor
    outside = (*OUTSIDE_COLOUR, 255)  # beyond the walls (apothem 1.231): the view's background, not black
    assert tuple(pixel(1.24, 0.0)) == outside and tuple(pixel(0.95, -0.95)) == outside
    assert tuple(pixel(1.2, 0.0)) != outside


def test_graph_layout_separates_parallel_transitions():
    fsm = parse_fsm("--nstates 2 --s0 0 --rwm0 5 --n0 2 --n0x0 0 --c0x0 5 --p0x0 0.2 --n0x1 0 --c0x1 0 --p0x1 0.3 "
                    "--s1 1 --n1 1 --n1x0 0 --c1x0 5 --p1x0 0.1")
    layout = graph_layout(fsm)
    assert layout.ids == ["s0", "s1", "s0:t0", "s0:t1", "s1:t0"]
    assert layout.labels[2:] == ["fixed prob. β=0.2", "black floor β=0.3", "fixed prob. β=0.1"]
    assert layout.labels[0].format(7) == "s0 exploration: 7"
    assert not overlapping(layout.boxes())
    assert layout.edges == [("s0", "s0:t0"), ("s0:t0", "s1"), ("s0", "s0:t1"), ("s0:t1", "s1"),
                            ("s1", "s1:t0"), ("s1:t0", "s0")]


def test_without_a_sink_nothing_is_recorded_and_rerun_is_not_imported():
    code = ("import sys; import viz, optimizer.cli; from viz import open_recording; "
            "assert open_recording() is None; assert 'rerun' not in sys.modules, 'rerun imported'")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr


def _record_in_worker(args: tuple[str, int, str | None]) -> str:
    path, seed, recording_id = args
    return write_run(Path(path), hand_trace(seed), recording_id)


def test_recordings_from_worker_processes_stay_separate(tmp_path):
    explicit = [str(uuid.uuid4()), str(uuid.uuid4())]
    jobs = [(str(tmp_path / f"w{k}.rrd"), k, explicit[k] if k < 2 else None) for k in range(4)]
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("forkserver")) as pool:
        ids = list(pool.map(_record_in_worker, jobs))
    assert ids[:2] == explicit and len(set(ids)) == 4  # default ids are fresh per recording, not per process
    for (path, seed, _), rid in zip(jobs, ids, strict=True):
        rrd = load_rrd(path)
        assert rrd.recording_ids == [rid]
        expected = hand_trace(seed)
        assert np.allclose(np.array(rrd["run/arena/robots"].columns["Points2D:positions"]), expected.poses[:, :, :2])
        assert rrd["run/arena/robots"].rows["step"] == T  # nothing from another worker's run


FSM455 = Path(__file__).with_name("data").joinpath("chocolate_foraging_elites.txt").read_text().splitlines()[0]


SAFE_GLYPHS = {chr(c) for c in range(32, 127)} | {chr(c) for c in range(0x391, 0x3CA)} | set("•→↑\n")


def shown_entities(rrd) -> list[str]:
    """Entities that hold something to draw (not only an annotation context or recording properties)."""
    return [p for p, e in rrd.entities.items() if not p.startswith("/__properties")
            and any(not c.startswith("AnnotationContext:") for c in [*e.static, *e.columns])]


def crossing_edges(positions: dict, boxes: dict, edges: list[tuple[str, str]]) -> list[tuple[str, str, str]]:
    """(source, target, node) for every edge, a straight line between node centres, that passes through
    the inside of the (x0, y0, x1, y1) box of a node other than its two ends."""
    def hits(a, b, box) -> bool:  # Liang-Barsky clipping of segment a-b to the box
        lo, hi = 0.0, 1.0
        for p, q in ((a[0] - b[0], a[0] - box[0]), (b[0] - a[0], box[2] - a[0]),
                     (a[1] - b[1], a[1] - box[1]), (b[1] - a[1], box[3] - a[1])):
            if p == 0 and q < 0:
                return False
            if p < 0:
                lo = max(lo, q / p)
            elif p > 0:
                hi = min(hi, q / p)
        return lo < hi

    return [(u, v, n) for u, v in edges for n in boxes
            if n not in (u, v) and hits(positions[u], positions[v], boxes[n])]


def label_boxes(rrd, prefix: str) -> list[tuple[float, float, float, float]]:
    """The FSM graph's label boxes as the viewer gets them: the logged positions, and for each node the
    room a label needs (`label_size`) at its largest over the run."""
    from viz.graph_layout import label_size

    graph = rrd[f"{prefix}/fsm"]
    sizes = np.array([[label_size(text) for text in row] for row in graph.columns["GraphNodes:labels"]]).max(axis=0)
    return [(x - w / 2, y - h / 2, x + w / 2, y + h / 2)
            for (x, y), (w, h) in zip(graph.static["GraphNodes:positions"], sizes, strict=True)]


def test_a_run_of_fsm_455_opens_on_plots_that_do_not_lie_and_a_legible_graph(tmp_path):
    """FSM 455 (5 states, 11 transitions) in the shelter, whose light stands outside the walls."""
    from tests.rrd_reader import load_blueprint
    from viz import record_simulations

    rec = open_recording(tmp_path / "run.rrd")
    record_simulations(rec, FSM455, "shelter", [1], steps=120, robots=20)
    close_recording(rec)
    rrd, blueprint = load_rrd(tmp_path / "run.rrd"), load_blueprint(tmp_path / "run.rrd")

    for name in ("reward", "objective"):  # 0/1 rewards keep their height when steps share a pixel
        assert rrd[f"run/plots/{name}"].static["SeriesLines:aggregation_policy"] == [3], name  # 3 = Max
    timed = [v for v in blueprint.views if v.kind in ("TimeSeries", "StateTimeline")]
    assert len(timed) == 4
    for view in timed:  # the whole run, not a window around the cursor
        assert view.properties["TimeAxis"]["TimeAxis:view_range"] == [{"start": None, "end": None}], view.name
    for path in shown_entities(rrd):
        assert blueprint.showing(path), f"{path} is in no view"
    assert blueprint.panels["time_panel"]["TimePanelBlueprint:timeline"] == ["step"]
    # 20 lanes, each its own entity named r01..r20 (the name the viewer writes above it), all in one view
    lanes = sorted(p for p in rrd.entities if p.startswith("/run/robot_states/"))
    assert lanes == [f"/run/robot_states/r{r:02d}" for r in range(1, 21)]
    lane_view = next(v for v in timed if v.kind == "StateTimeline")
    assert all(lane_view.shows(p) for p in lanes)

    boxes = label_boxes(rrd, "run")
    assert len(boxes) == 5 + 11 and not overlapping(boxes)
    (gx0, gx1), (gy0, gy1) = next(v for v in blueprint.views if v.kind == "Graph").properties[
        "VisualBounds2D"]["VisualBounds2D:range"][0].values()
    assert all(gx0 <= b[0] and b[2] <= gx1 and gy0 <= b[1] and b[3] <= gy1 for b in boxes)  # none clipped
    # no edge (state -> condition -> target) passes behind a label that is not one of its ends
    graph = rrd["run/fsm"]
    ids = graph.static["GraphNodes:node_ids"]
    edges = [(e["first"], e["second"]) for e in graph.static["GraphEdges:edges"]]
    assert len(edges) == 2 * 11
    positions = dict(zip(ids, graph.static["GraphNodes:positions"], strict=True))
    assert crossing_edges(positions, dict(zip(ids, boxes, strict=True)), edges) == []
    labels = rrd["run/fsm"].columns["GraphNodes:labels"][0]
    assert labels[1].startswith("s1 exploration: ") and labels[4].startswith("s4 exploration: ")

    # the viewer panics on a glyph its font (Inter) lacks, e.g. "█": labels keep to Latin, Greek, arrows, "•"
    texts = [t for row in rrd["run/fsm"].columns["GraphNodes:labels"] for t in row]
    texts += rrd["run/arena/legend"].static["Points2D:labels"] + rrd["run/robot_states/r01"].static[
        "StateConfiguration:labels"] + rrd["run/arena/light"].static["Points2D:labels"]
    assert set("".join(texts)) <= SAFE_GLYPHS, set("".join(texts)) - SAFE_GLYPHS

    arena = next(v for v in blueprint.views if v.kind == "2D")
    (ax0, ax1), (ay0, ay1) = arena.properties["VisualBounds2D"]["VisualBounds2D:range"][0].values()
    light = rrd["run/arena/light"].static["Points2D:positions"][0]
    legend = rrd["run/arena/legend"]
    assert legend.static["Points2D:labels"] == state_labels(parse_fsm(FSM455, max_states=None))
    for x, y in [light, *legend.static["Points2D:positions"]]:  # drawn +y up: view y = -y
        assert ax0 < x < ax1 and ay0 < -y < ay1


def test_lanes_show_each_robots_majority_state_per_window():
    from viz.run import segments

    state = np.array([[0, 1, 0, 1, 1, 1, 2, 2, 2, 2],   # flips, then settles in 1, then 2
                      [2, 2, 2, 2, 2, 2, 2, 2, 2, 2]])
    (starts0, major0), (starts1, major1) = segments(state, 3, window=3)
    assert starts0.tolist() == [0, 3, 6] and major0.tolist() == [0, 1, 2]  # windows [0 1 0] [1 1 1] [2 2 2] [2]
    assert starts1.tolist() == [0] and major1.tolist() == [2]  # each robot's own changes only
    assert [(s.tolist(), m.tolist()) for s, m in segments(np.zeros((2, 7), dtype=np.int8), 2, window=3)] == [
        ([0], [0]), ([0], [0])]  # no change: one segment


def test_run_summary_keeps_the_objective_at_window_ends_and_sums_rewards():
    from viz.run import run_summary

    reward = np.array([0, 1, 0, 0, 1, 1, 0, 1.0])
    bars, starts = run_summary(np.cumsum(reward), 3, cumulative=True)
    assert starts.tolist() == [0, 3, 6] and bars.tolist() == [1, 3, 4]  # o at steps 2, 5, 7 (the last)
    bars, _ = run_summary(reward, 3, cumulative=False)
    assert bars.tolist() == [1, 2, 1]  # no reward lost between bars


def test_graph_layout_of_random_fsms_keeps_edges_off_other_labels():
    """Random designs of up to 6 states, 1..4 transitions each: no two labels overlap, and no edge passes
    behind a label that is not one of its ends."""
    from optimizer.mutations import random_design

    rng = np.random.default_rng(0)
    for _ in range(20):
        fsm = random_design(rng, 6)
        layout = graph_layout(fsm)
        boxes = dict(zip(layout.ids, layout.boxes(), strict=True))
        assert not overlapping(list(boxes.values()))
        positions = dict(zip(layout.ids, layout.positions, strict=True))
        assert crossing_edges(positions, boxes, layout.edges) == [], fsm
