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
from viz.arena import floor_image
from viz.run import graph_layout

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
    assert [(c["class_id"], c["class_description"]["info"]["label"]) for c in context] == list(enumerate(labels))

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
    assert np.array_equal(np.array(rrd["run/robot_state"].columns["Scalars:scalars"]), trace.state.T)

    graph = rrd["run/fsm"]
    assert graph.rows["step"] == T
    first = graph.columns["GraphNodes:labels"][0][:3]
    assert first == [f"{labels[k]}: {int((trace.state[:, 0] == k).sum())}" for k in range(3)]
    edges = graph.static["GraphEdges:edges"]
    assert {"first": "s0", "second": "s0:t0"} in edges and {"first": "s0:t1", "second": "s2"} in edges

    for i in range(R):  # one lane per robot, one row per state change (and t = 0)
        lane = rrd[f"run/state_timeline/r{i:02d}"]
        changes = np.flatnonzero(np.r_[True, trace.state[i, 1:] != trace.state[i, :-1]])
        assert lane.times["step"] == changes.tolist()
        assert [s[0] for s in lane.columns["StateChange:state"]] == [labels[s] for s in trace.state[i, changes]]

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
    assert pixel(1.24, 0.0)[3] == 0 and pixel(0.95, -0.95)[3] == 0  # beyond the walls (apothem 1.231)
    assert pixel(1.2, 0.0)[3] == 255


def test_graph_layout_separates_parallel_transitions():
    fsm = parse_fsm("--nstates 2 --s0 0 --rwm0 5 --n0 2 --n0x0 0 --c0x0 5 --p0x0 0.2 --n0x1 0 --c0x1 0 --p0x1 0.3 "
                    "--s1 1 --n1 1 --n1x0 0 --c1x0 5 --p1x0 0.1")
    ids, positions, labels, edges = graph_layout(fsm)
    assert ids == ["s0", "s1", "s0:t0", "s0:t1", "s1:t0"]
    assert labels == ["fixed prob. β=0.2", "black floor β=0.3", "fixed prob. β=0.1"]
    assert len(set(positions)) == len(positions)
    assert edges == [("s0", "s0:t0"), ("s0:t0", "s1"), ("s0", "s0:t1"), ("s0:t1", "s1"),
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
