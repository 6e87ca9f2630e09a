"""viz: a search's recording (read back, verified), and recording never changes results (search, simulate)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from optimizer.cli import app
from optimizer.search import SearchConfig, search
from sim.trace import TraceSet
from tests.rrd_reader import load_rrd
from tests.test_viz import FSM3, hand_trace
from viz import SearchRecorder, close_recording, open_recording

# Tiny but real: one acceptance, then a restart (patience 1), then the budget runs out.
SMALL = dict(mission="aggregation", budget=21, top_k=2, neighbours=6, runs=3, steps=60, robots=6, seed=7,
             estimator="dwis", patience=1, restart=True)
FSM = "--nstates 2 --s0 0 --rwm0 5 --n0 1 --n0x0 0 --c0x0 5 --p0x0 0.25 --s1 1 --n1 1 --n1x0 0 --c1x0 5 --p1x0 0.1"


def events(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]


def test_search_recording_reads_back_and_does_not_change_the_search(tmp_path):
    config = SearchConfig(**SMALL)
    plain = search(config, tmp_path / "plain")
    rec = open_recording(tmp_path / "search.rrd")
    recorder = SearchRecorder(rec)
    recorded = search(config, tmp_path / "rec", on_event=recorder)
    close_recording(rec)
    assert recorded == plain and events(tmp_path / "rec") == events(tmp_path / "plain")
    log = events(tmp_path / "rec")
    decisions = [e for e in log if e["event"] == "decision"]
    restarts = [e for e in log if e["event"] == "restart"]

    rrd = load_rrd(tmp_path / "search.rrd")
    assert rrd.recording_ids == [rec.get_recording_id()] and rrd.blueprints >= 1
    # scores against simulations spent: the last current/best are the search's
    best = rrd["search/scores/best"]
    assert best.columns["Scalars:scalars"][-1] == [recorded.best_mean]
    assert best.times["simulations"] == sorted(best.times["simulations"])
    assert best.times["simulations"][-1] == recorded.budget_used
    # estimate vs measured: one point per simulated candidate, and the diagonal
    candidates = [e for e in log if e["event"] == "measure" and e["role"] == "candidate"]
    points = rrd["search/estimate_vs_measured/plot/points"].columns["Points2D:positions"][-1]
    assert len(points) == len(candidates) == rrd["search/estimate_error"].rows["simulations"]
    predictions = {c["fsm"]: c["prediction"] for e in log if e["event"] == "neighbourhood" for c in e["candidates"]}
    assert np.allclose(points, [(predictions[e["fsm"]], e["mean"]) for e in candidates])
    assert rrd["search/estimate_vs_measured/plot"].static["Transform3D:scale"] == [[1.0, -1.0, 1.0]]
    assert rrd["search/neighbourhood/predictions"].rows["iteration"] == recorded.iterations
    # the decision log says which mutation was accepted and why
    texts = [t[0] for t in rrd["search/log"].columns["TextLog:text"]]
    accepted = [t for t in texts if "ACCEPTED" in t]
    assert len(accepted) == recorded.accepted
    assert all(e["label"] in t and e["reason"] in t for e, t in zip([e for e in decisions if e["accepted"]],
                                                                    accepted, strict=True))
    assert sum("rejected" in t for t in texts) == len(decisions) - recorded.accepted
    assert sum("restart from a perturbed best" in t for t in texts) == len(restarts)
    assert "search ended" in texts[-1]
    # one replayed run per current FSM (initial, accepted, restart), on its own timeline, first seed
    currents = [e for e in log if (e["event"] == "measure" and e["role"] == "initial")
                or (e["event"] == "decision" and e["accepted"]) or e["event"] == "restart"]
    assert len(recorder.replays) == len(currents) == 1 + recorded.accepted + len(restarts)
    measured = {e["fsm"]: e["scores"] for e in log if e["event"] == "measure"}
    for k, (event, run) in enumerate(zip(currents, recorder.replays, strict=True)):
        robots = rrd[f"search/accepted/{k}/arena/robots"]
        assert robots.rows == {f"accepted_{k}_step": config.steps, f"accepted_{k}_time": config.steps,
                               "replay_step": config.steps}
        assert np.array_equal(np.array(robots.columns["Points2D:class_ids"]), run.trace.state.T)
        text = event["fsm"].split(" ", 2)[2] if event["fsm"].startswith("--fsm-config") else event["fsm"]
        assert run.score == measured[text][0]  # poses recorded, same run as the search's first seed
    done = subprocess.run([sys.executable, "-m", "rerun", "rrd", "verify", str(tmp_path / "search.rrd")],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr


def test_recorder_on_scripted_events_logs_decisions_scatter_and_replays(tmp_path):
    """Every event kind, deterministic: an acceptance, a rejection, a restart (fake simulator)."""
    T, R = hand_trace().steps, hand_trace().robots
    fsm = {k: FSM3.replace("--rwm0 5", f"--rwm0 {k}") for k in (6, 7, 8, 9, 10)}
    calls = []

    def fake_simulate(text, mission, seed, *, steps, robots, record_poses):
        calls.append((text, mission, seed, steps, robots, record_poses))
        return hand_trace(seed=len(calls))

    def cand(k: int, prediction: float) -> dict:
        return {"fsm": fsm[k], "label": f"m{k}", "prediction": prediction, "ess": 10.0 * k}

    def measure(it: int, role: str, k: int | None, mean: float, used: int) -> dict:
        return {"event": "measure", "iteration": it, "role": role, "fsm": FSM3 if k is None else fsm[k],
                "label": "" if k is None else f"m{k}", "scores": [mean] * 3, "mean": mean, "charged_runs": 3,
                "budget_used": used}

    script = [
        {"event": "start", "version": 1, "seeds": [11, 12, 13],
         "config": {"mission": "foraging", "steps": T, "robots": R, "seed": 0, "budget": 18, "runs": 3, "top_k": 2,
                    "neighbours": 3, "estimator": "dwis", "rank_by": "estimate", "patience": 1}},
        measure(0, "initial", None, 2.0, 3),
        {"event": "neighbourhood", "iteration": 1, "ranker": "dwis", "rank_by": "estimate",
         "candidates": [cand(6, 2.5), cand(7, 1.0), cand(8, 3.0)], "order": [2, 0, 1]},
        measure(1, "candidate", 8, 2.8, 6), measure(1, "candidate", 6, 1.5, 9),
        {"event": "decision", "iteration": 1, "accepted": True, "fsm": fsm[8], "label": "m8", "mean": 2.8,
         "current_mean": 2.0, "budget_used": 9, "reason": "measured 2.8 > current 2"},
        {"event": "neighbourhood", "iteration": 2, "ranker": "dwis", "rank_by": "estimate",
         "candidates": [cand(9, 2.0)], "order": [0]},
        measure(2, "candidate", 9, 2.1, 12),
        {"event": "decision", "iteration": 2, "accepted": False, "fsm": fsm[9], "label": "m9", "mean": 2.1,
         "current_mean": 2.8, "budget_used": 12, "reason": "best of 1 measured 2.1 <= current 2.8"},
        measure(2, "restart", 10, 1.0, 15),
        {"event": "restart", "iteration": 2, "fsm": fsm[10], "mean": 1.0},
        {"event": "end", "best_fsm": fsm[8], "best_mean": 2.8, "budget_used": 15, "iterations": 2, "accepted": 1,
         "reason": "budget", "estimator": "dwis"},
    ]
    rec = open_recording(tmp_path / "s.rrd")
    recorder = SearchRecorder(rec, simulate=fake_simulate)
    for event in script:
        recorder(event)
    close_recording(rec)

    assert calls == [(f, "foraging", 11, T, R, True) for f in (FSM3, fsm[8], fsm[10])]  # first seed, with poses
    rrd = load_rrd(tmp_path / "s.rrd")
    assert rrd.blueprints == 4  # the first layout, then one more tab after each replay
    for k in range(3):
        assert rrd[f"search/accepted/{k}/arena/robots"].rows == {f"accepted_{k}_step": T, f"accepted_{k}_time": T,
                                                                 "replay_step": T}
        assert rrd[f"search/accepted/{k}/fsm"].rows[f"accepted_{k}_step"] == T
    points = rrd["search/estimate_vs_measured/plot/points"]
    assert np.allclose(points.columns["Points2D:positions"][-1], [[3.0, 2.8], [2.5, 1.5], [2.0, 2.1]])
    assert points.times["iteration"] == [1, 1, 2]
    colours = points.columns["Points2D:colors"][-1]
    assert colours[0] == colours[1] != colours[2]  # the latest iteration is highlighted
    assert np.ravel(rrd["search/estimate_error"].columns["Scalars:scalars"]).tolist() == \
        pytest.approx([0.2, 1.0, -0.1])
    bars = rrd["search/neighbourhood/predictions"]
    assert bars.times["iteration"] == [1, 2]
    assert np.ravel(bars.columns["BarChart:values"][0][0]["buffer"]).tolist() == [3.0, 2.5, 1.0]  # rank order
    current, best = rrd["search/scores/current"], rrd["search/scores/best"]
    assert np.ravel(current.columns["Scalars:scalars"]).tolist() == [2.0, 2.8, 2.8, 1.0]
    assert np.ravel(best.columns["Scalars:scalars"]).tolist() == [2.0, 2.8, 2.8, 2.8]
    assert current.times["simulations"] == [3, 9, 12, 15]
    log = rrd["search/log"]
    texts = [t[0] for t in log.columns["TextLog:text"]]
    levels = [t[0] for t in log.columns["TextLog:level"]]
    assert "it 1: ACCEPTED 'm8': measured 2.8 > current 2" in texts
    assert levels[texts.index("it 1: ACCEPTED 'm8': measured 2.8 > current 2")] == "INFO"
    rejected = [t for t in texts if t.startswith("it 2: rejected")]
    assert rejected == ["it 2: rejected (best candidate 'm9'): best of 1 measured 2.1 <= current 2.8"]
    assert any(t.startswith("it 2: no improvement") for t in texts) and "WARN" in levels
    assert "m8" in texts[[i for i, t in enumerate(texts) if "neighbours ranked" in t][0]]
    assert fsm[8] in rrd["search/result"].columns["TextDocument:text"][-1][0]


def test_a_failing_recorder_warns_once_and_the_search_goes_on(tmp_path):
    def broken(*args, **kwargs):
        raise OSError("disk full")

    rec = open_recording(tmp_path / "search.rrd")
    recorder = SearchRecorder(rec, simulate=broken, strict=False)
    config = SearchConfig(**{**SMALL, "budget": 9, "patience": 0, "restart": False})
    with pytest.warns(UserWarning, match="recording stopped"):
        result = search(config, tmp_path / "out", on_event=recorder)
    close_recording(rec)
    assert recorder.failed and result == search(config, tmp_path / "plain")


def invoke(*args: str) -> dict:
    result = CliRunner().invoke(app, list(args), catch_exceptions=False)
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def test_cli_search_gives_the_same_result_with_and_without_rrd(tmp_path):
    options = ["search", "--mission", "aggregation", "--budget", "9", "--top-k", "2", "--neighbours", "4",
               "--runs", "3", "--steps", "40", "--robots", "5", "--seed", "3", "--json"]
    plain = invoke(*options, "--out", str(tmp_path / "plain"))
    recorded = invoke(*options, "--out", str(tmp_path / "rec"), "--rrd", str(tmp_path / "s.rrd"))
    assert {**plain, "out": None} == {**recorded, "out": None}
    assert events(tmp_path / "plain") == events(tmp_path / "rec")
    rrd = load_rrd(tmp_path / "s.rrd")
    assert rrd.application_ids == ["pfsm_search"]  # its own layout in the viewer, apart from runs'
    assert rrd["search/accepted/0/arena/robots"].rows["accepted_0_step"] == 40
    assert "search ended" in rrd["search/log"].columns["TextLog:text"][-1][0]


def test_cli_simulate_gives_the_same_scores_and_traces_with_and_without_rrd(tmp_path):
    options = ["simulate", "--mission", "foraging", "--fsm", FSM, "--runs", "2", "--steps", "50", "--robots", "5",
               "--seed", "4", "--json"]
    plain = invoke(*options, "--out", str(tmp_path / "plain.npz"))
    recorded = invoke(*options, "--out", str(tmp_path / "rec.npz"), "--rrd", str(tmp_path / "sim.rrd"),
                      "--record-runs", "2")
    assert {**plain, "out": None} == {**recorded, "out": None}
    a, b = TraceSet.load(tmp_path / "plain.npz"), TraceSet.load(tmp_path / "rec.npz")
    for name in ("state", "next_state", "checked", "fired", "neighbours", "ground", "scores", "objective"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    rrd = load_rrd(tmp_path / "sim.rrd")
    assert rrd.application_ids == ["pfsm_simulate"] and rrd.blueprints == 1
    for k in range(2):  # every recorded run is the run of the table (same seed, same states)
        robots = rrd[f"runs/{k}/arena/robots"]
        assert robots.rows == {"step": 50, "sim_time": 50}
        assert np.array_equal(np.array(robots.columns["Points2D:class_ids"]), a.state[k].T)
        assert np.ravel(rrd[f"runs/{k}/plots/objective"].columns["Scalars:scalars"])[-1] == plain["scores"][k]


def test_cli_rejects_bad_sinks_before_simulating(tmp_path):
    result = CliRunner().invoke(app, ["simulate", "-m", "foraging", "--fsm", FSM, "--connect", "http://x"])
    assert result.exit_code != 0
    from optimizer.cli import main

    with pytest.raises(SystemExit) as exit_info:
        main(["simulate", "-m", "foraging", "--fsm", FSM, "--rrd", str(tmp_path)])
    assert exit_info.value.code == 2
