"""viz: a search's recording (read back, verified), and recording never changes results (search, simulate)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from optimizer import SearchConfig, search
from optimizer.cli import app
from sim.trace import TraceSet
from tests.rrd_reader import load_blueprint, load_rrd
from tests.test_viz import FSM3, hand_trace, shown_entities
from viz import SearchRecorder, close_recording, open_recording
from viz.plots import PLOT_H, PLOT_W, SCATTER_BOUNDS

# Tiny but real: a population start (with drops), sideways moves, two restarts (patience 1), an
# improvement, a no-move, complete measurements of visible candidates, test scores; then the budget ends.
SMALL = dict(mission="aggregation", budget=42, top_k=2, neighbours=6, runs=3, steps=60, robots=6, seed=2,
             estimator="dwis", patience=1, restart=True, population=3, test_runs=2, invisible_slots=1,
             race_alpha=0.1, restart_designs=1)
FSM = "--nstates 2 --s0 0 --rwm0 5 --n0 1 --n0x0 0 --c0x0 5 --p0x0 0.25 --s1 1 --n1 1 --n1x0 0 --c1x0 5 --p1x0 0.1"


def events(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]


def scatter_of(log: list[dict]) -> list[tuple[float, float]]:
    """(predicted gain, measured gain) of each visible candidate measured on all seeds, from the log alone:
    the gain measured against the current mean that iteration's decision reports."""
    runs = log[0]["config"]["runs"]
    current = {e["iteration"]: e["current_mean"] for e in log if e["event"] == "decision"}
    points, gains = [], {}
    for e in log:
        if e["event"] == "neighbourhood":
            gains = {c["fsm"]: c["delta"] for c in e["candidates"] if c["evidence"] == "visible"}
        elif e["event"] == "measure" and e["role"] == "candidate" and e["runs"] == runs and e["fsm"] in gains:
            points.append((gains[e["fsm"]], e["mean"] - current[e["iteration"]]))
    return points


def test_search_recording_reads_back_and_does_not_change_the_search(tmp_path):
    config = SearchConfig(**SMALL)
    plain = search(config, tmp_path / "plain")
    rec = open_recording(tmp_path / "search.rrd")
    recorder = SearchRecorder(rec)
    recorded = search(config, tmp_path / "rec", on_event=recorder)
    close_recording(rec)
    assert recorded == plain and events(tmp_path / "rec") == events(tmp_path / "plain")
    log = events(tmp_path / "rec")
    kinds = [e["event"] for e in log]
    decisions = [e for e in log if e["event"] == "decision"]
    moves = [e for e in decisions if e["accepted"]]
    restarts = [e for e in log if e["event"] == "restart"]
    # the configuration covers what the recorder shows (a change of SMALL or of the search must keep it so)
    assert "population" in kinds and "drop" in kinds and restarts and kinds.count("test") == 2
    assert recorded.accepted >= 1 and any(not e["improved"] for e in moves) and len(moves) < len(decisions)
    expected = scatter_of(log)
    assert len(expected) >= 2

    rrd = load_rrd(tmp_path / "search.rrd")
    assert rrd.recording_ids == [rec.get_recording_id()] and rrd.blueprints >= 1
    # scores against simulations spent: the last current/best are the search's
    best = rrd["search/scores/best"]
    assert best.columns["Scalars:scalars"][-1] == [recorded.best_mean]
    assert best.times["simulations"] == sorted(best.times["simulations"])
    assert best.times["simulations"][-1] == recorded.budget_used
    # predicted vs measured gain: one point per visible candidate measured on all seeds, and the diagonal
    points = rrd["search/estimate_vs_measured/plot/points"].columns["Points2D:positions"][-1]
    assert np.allclose(points, expected)
    errors = np.ravel(rrd["search/estimate_error"].columns["Scalars:scalars"])
    assert np.allclose(errors, [p - m for p, m in expected])
    complete = [e for e in log if e["event"] == "measure" and e["role"] == "candidate" and e["runs"] == config.runs]
    candidates = np.ravel(rrd["search/scores/candidates"].columns["Scalars:scalars"]).tolist()
    assert candidates == [e["mean"] for e in complete]
    # the plot's transform maps every point into the fixed frame, drawn +y up (the view's y points down)
    transform = rrd["search/estimate_vs_measured/plot"].static
    (sx, sy, _), (tx, ty, _) = transform["Transform3D:scale"][0], transform["Transform3D:translation"][0]
    assert sx > 0 > sy
    framed = np.array(points) * [sx, sy] + [tx, ty]
    assert (framed[:, 0] > 0).all() and (framed[:, 0] < PLOT_W).all()
    assert (framed[:, 1] < 0).all() and (framed[:, 1] > -PLOT_H).all()
    # the neighbourhood chart: the visible candidates' predicted gains, largest first, once per iteration
    bars = rrd["search/neighbourhood/predictions"]
    assert bars.rows["iteration"] == recorded.iterations == kinds.count("neighbourhood")
    for values, e in zip(bars.columns["BarChart:values"], [e for e in log if e["event"] == "neighbourhood"],
                         strict=True):
        gains = sorted((c["delta"] for c in e["candidates"] if c["evidence"] == "visible"), reverse=True)
        assert np.ravel(values[0]["buffer"]).tolist() == gains[:2 * config.top_k]  # the contenders
    # the decision log says which mutation was accepted and why; drops, restarts, tests, end
    texts = [t[0] for t in rrd["search/log"].columns["TextLog:text"]]
    accepted = [t for t in texts if "ACCEPTED" in t]
    assert len(accepted) == len(moves)
    assert all(e["label"] in t and e["reason"] in t for e, t in zip(moves, accepted, strict=True))
    assert sum(": no move" in t for t in texts) == len(decisions) - len(moves)
    assert sum(": dropped '" in t for t in texts) == kinds.count("drop")
    assert sum("restart from a perturbed best" in t for t in texts) == len(restarts)
    assert sum(t.startswith("test: the") for t in texts) == 2
    assert "search ended" in texts[-1]
    result = rrd["search/result"].columns["TextDocument:text"][-1][0]
    assert f"| best | {recorded.best_mean:.6g} | {recorded.best_test_mean:.6g} |" in result
    assert f"| start | {recorded.start_mean:.6g} | {recorded.start_test_mean:.6g} |" in result
    # one replayed run per current FSM (population winner, moves, restarts), on its own timeline, first seed
    currents = [e for e in log if e["event"] == "population" or (e["event"] == "decision" and e["accepted"])
                or e["event"] == "restart"]
    assert len(recorder.replays) == len(currents) == 1 + len(moves) + len(restarts)
    latest: dict[str, float] = {}  # an FSM's score on the first seed of the epoch it was last measured in
    replayed = []  # ... when it became current: what its replay must reproduce
    for e in log:
        if e["event"] == "measure":
            latest[e["fsm"]] = e["scores"][0]
        if any(e is c for c in currents):
            replayed.append(latest[e["fsm"]])
    for k, run in enumerate(recorder.replays):
        robots = rrd[f"search/accepted/{k}/arena/robots"]
        # every step on the replay's timelines, and its last step once more on the search's
        assert robots.rows == {f"accepted_{k}_step": config.steps, f"accepted_{k}_time": config.steps,
                               "replay_step": config.steps, "simulations": 1, "iteration": 1}
        ids = np.array(robots.columns["Points2D:class_ids"])
        assert np.array_equal(ids[:-1], run.trace.state.T) and np.array_equal(ids[-1], run.trace.state[:, -1])
        assert run.score == replayed[k]  # poses recorded, the same run as the search's on that seed
    done = subprocess.run([sys.executable, "-m", "rerun", "rrd", "verify", str(tmp_path / "search.rrd")],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr


CONFIG = {"mission": "foraging", "budget": 30, "runs": 3, "top_k": 3, "neighbours": 6, "estimator": "dwis",
          "rank_by": "ei", "invisible_slots": 1, "invisible_ranker": "random", "race_first": 2, "race_alpha": 0.1,
          "population": 2, "sideways": 3, "seed": 0, "patience": 1, "progress": "fresh", "restart": True,
          "initial": None, "test_runs": 2}


def test_recorder_on_scripted_events_logs_decisions_scatter_and_replays(tmp_path):
    """Every event kind, deterministic (fake simulator): a population start with a drop, a race with a drop,
    an improvement, a sideways move, an iteration with nothing visible and no survivor, a restart above the
    best (which stays the best), test scores, the end."""
    T, R = hand_trace().steps, hand_trace().robots
    fsm = {k: FSM3.replace("--rwm0 5", f"--rwm0 {k}") for k in range(4, 14)}
    calls = []

    def fake_simulate(text, mission, seed, *, steps, robots, record_poses):
        calls.append((text, mission, seed, steps, robots, record_poses))
        return hand_trace(seed=len(calls))

    def cand(k: int, evidence: str, delta: float | None = None, ess: float | None = None) -> dict:
        out = {"fsm": fsm[k], "label": f"m{k}", "evidence": evidence}
        if delta is not None:
            out.update(prediction=2.0 + delta, delta=delta, p_improve=0.5, expected_gain=max(delta, 0.0),
                       lower=delta - 1.0, ess=ess)
        return out

    def measure(it: int, role: str, k: int | None, mean: float, runs: int, used: int, slot: str = "") -> dict:
        return {"event": "measure", "iteration": it, "role": role, "fsm": FSM3 if k is None else fsm[k],
                "label": "random design 0" if k is None else f"m{k}", "slot": slot or role, "scores": [mean] * runs,
                "mean": mean, "runs": runs, "new_runs": runs if runs < 3 else 1, "budget_used": used}

    def drop(it: int, k: int, runs: int, mean: float, slot: str) -> dict:
        return {"event": "drop", "iteration": it, "fsm": fsm[k], "label": f"m{k}", "slot": slot, "runs": runs,
                "p": 0.01, "mean": mean, "reason": "paired t-test: worse than the current (p = 0.01 < 0.1)"}

    def decision(it: int, k: int | None, mean: float | None, current: float, used: int, improved: bool,
                 accepted: bool, reason: str) -> dict:
        return {"event": "decision", "iteration": it, "accepted": accepted, "improved": improved,
                "fsm": None if k is None else fsm[k], "label": None if k is None else f"m{k}",
                "slot": None if k is None else "visible", "mean": mean, "current_mean": current,
                "budget_used": used, "reason": reason}

    script = [
        {"event": "start", "version": 2, "seeds": [11, 12, 13], "config": {**CONFIG, "steps": T, "robots": R}},
        measure(0, "population", None, 2.0, 2, 4), measure(0, "population", 4, 1.0, 2, 4),
        drop(0, 4, 2, 1.0, "population"), measure(0, "population", None, 2.0, 3, 5),
        {"event": "population", "size": 2, "fsm": FSM3, "label": "random design 0", "scores": [2.0] * 3,
         "mean": 2.0, "budget_used": 5},
        {"event": "neighbourhood", "iteration": 1, "ranker": "dwis", "rank_by": "ei",
         "candidates": [cand(6, "visible", 0.5, 60.0), cand(7, "visible", -1.0, 70.0), cand(8, "visible", 1.0, 80.0),
                        cand(5, "duplicate"), cand(4, "noop"), cand(9, "invisible"), cand(10, "flat", 0.0, 5.0)],
         "chosen": [2, 0, 5], "slots": ["visible", "visible", "invisible"]},
        measure(1, "candidate", 8, 2.5, 2, 11, "visible"), measure(1, "candidate", 6, 1.0, 2, 11, "visible"),
        measure(1, "candidate", 9, 0.5, 2, 11, "invisible"), drop(1, 9, 2, 0.5, "invisible"),
        measure(1, "candidate", 8, 2.8, 3, 13, "visible"), measure(1, "candidate", 6, 1.5, 3, 13, "visible"),
        decision(1, 8, 2.8, 2.0, 13, True, True, "paired improvement +0.8 over 3 seeds"),
        {"event": "neighbourhood", "iteration": 2, "ranker": "dwis", "rank_by": "ei",
         "candidates": [cand(9, "visible", -0.2), cand(10, "flat", 0.0, 5.0)], "chosen": [0, 1],
         "slots": ["visible", "invisible"]},
        measure(2, "candidate", 9, 2.9, 2, 17, "visible"), measure(2, "candidate", 10, 2.7, 2, 17, "invisible"),
        measure(2, "candidate", 9, 2.8, 3, 19, "visible"), measure(2, "candidate", 10, 2.8, 3, 19, "invisible"),
        decision(2, 9, 2.8, 2.8, 19, False, True, "sideways move 1/3: equal to the current on average"),
        {"event": "neighbourhood", "iteration": 3, "ranker": "dwis", "rank_by": "ei",
         "candidates": [cand(8, "duplicate"), cand(11, "invisible")], "chosen": [1], "slots": ["invisible"]},
        measure(3, "candidate", 11, 1.0, 2, 21, "invisible"), drop(3, 11, 2, 1.0, "invisible"),
        decision(3, None, None, 2.8, 21, False, False, "all 1 raced candidates dropped"),
        measure(3, "restart", 12, 3.5, 3, 24), {"event": "restart", "iteration": 3, "fsm": fsm[12], "mean": 3.5},
        {"event": "test", "fsm": FSM3, "which": "start", "scores": [1.0, 2.0], "mean": 1.5},
        {"event": "test", "fsm": fsm[8], "which": "best", "scores": [2.0, 2.5], "mean": 2.25},
        {"event": "end", "best_fsm": fsm[8], "best_mean": 2.8, "best_test_mean": 2.25, "start_fsm": FSM3,
         "start_mean": 2.0, "start_test_mean": 1.5, "budget_used": 24, "test_runs_used": 4, "iterations": 3,
         "accepted": 1, "reason": "budget", "estimator": "dwis"},
    ]
    rec = open_recording(tmp_path / "s.rrd")
    recorder = SearchRecorder(rec, simulate=fake_simulate)
    for event in script:
        recorder(event)
    close_recording(rec)

    currents = (FSM3, fsm[8], fsm[9], fsm[12])  # population winner, improvement, sideways move, restart
    assert calls == [(f, "foraging", 11, T, R, True) for f in currents]  # first seed, with poses
    rrd = load_rrd(tmp_path / "s.rrd")
    assert rrd.blueprints == 6  # the first layout, one more tab after each replay, and the final score range
    for k in range(4):
        assert rrd[f"search/accepted/{k}/arena/robots"].rows == {f"accepted_{k}_step": T, f"accepted_{k}_time": T,
                                                                 "replay_step": T, "simulations": 1, "iteration": 1}
        # the last step is shown on the search's timelines from their start: its tab is never empty there
        assert rrd[f"search/accepted/{k}/arena/robots"].times["simulations"] == [0]
        assert rrd[f"search/accepted/{k}/fsm"].times["iteration"] == [0]
        assert rrd[f"search/accepted/{k}/fsm"].rows[f"accepted_{k}_step"] == T
    # a replay's objective and reward also show on the search's timelines, as whole-run bar charts (static):
    # the objective at the end of each window of 1 % of the run, the reward summed over each window
    for k in range(4):
        run = hand_trace(seed=k + 1)  # what fake_simulate returned for replay k
        window = max(1, T // 100)
        objective = rrd[f"search/accepted/{k}/summary/objective"].static
        reward = rrd[f"search/accepted/{k}/summary/reward"].static
        starts = list(range(0, T, window))
        assert np.ravel(objective["BarChart:abscissa"][0]["buffer"]).tolist() == starts
        assert np.ravel(objective["BarChart:values"][0]["buffer"]).tolist() == [
            run.objective[min(s + window, T) - 1] for s in starts]
        assert np.ravel(reward["BarChart:values"][0]["buffer"]).tolist() == [
            run.reward[s:s + window].sum() for s in starts]
        assert np.ravel(reward["BarChart:values"][0]["buffer"]).sum() == pytest.approx(run.reward.sum())
        assert not rrd[f"search/accepted/{k}/summary/objective"].rows  # static: on every timeline
    # the scatter: visible candidates on all seeds only (not a race's first stage, a drop, or a flat/invisible one)
    points = rrd["search/estimate_vs_measured/plot/points"]
    assert np.allclose(points.columns["Points2D:positions"][-1], [[1.0, 0.8], [0.5, -0.5], [-0.2, 0.0]])
    assert points.times["iteration"] == [1, 1, 2]
    colours = points.columns["Points2D:colors"][-1]
    assert colours[0] == colours[1] != colours[2]  # the latest iteration is highlighted
    assert np.ravel(rrd["search/estimate_error"].columns["Scalars:scalars"]).tolist() == \
        pytest.approx([0.2, 1.0, -0.2])
    assert np.ravel(rrd["search/scores/predictions"].columns["Scalars:scalars"]).tolist() == \
        pytest.approx([3.0, 2.5, 2.6])  # current mean + predicted gain
    assert np.ravel(rrd["search/scores/candidates"].columns["Scalars:scalars"]).tolist() == [2.8, 1.5, 2.8, 2.8]
    # the neighbourhood: visible predicted gains, largest first (empty when nothing is visible)
    bars = rrd["search/neighbourhood/predictions"]
    assert bars.times["iteration"] == [1, 2, 3]
    assert [np.ravel(v[0]["buffer"]).tolist() for v in bars.columns["BarChart:values"]] == [[1.0, 0.5, -1.0], [-0.2],
                                                                                           []]
    assert np.ravel(bars.columns["BarChart:abscissa"][0][0]["buffer"]).tolist() == [0.5, 1.5, 2.5]  # ranks 1..3
    ranking = rrd["search/neighbourhood/ranking"].columns["TextDocument:text"]  # the bars' names
    assert "1. **+1**, ESS 80, raced (visible): m8" in ranking[0][0] and "3. **-1**, ESS 70: m7" in ranking[0][0]
    assert "also raced (not visible, or not in the top): m9 [invisible]" in ranking[0][0]
    ess = rrd["search/neighbourhood/ess"]  # in the same order; none in iteration 2 (an ESS missing)
    assert ess.times["iteration"] == [1, 3]
    assert np.ravel(ess.columns["BarChart:values"][0][0]["buffer"]).tolist() == [80.0, 60.0, 70.0]
    # current and best: a restart above the best is not the best (the search says so too)
    current, best = rrd["search/scores/current"], rrd["search/scores/best"]
    assert np.ravel(current.columns["Scalars:scalars"]).tolist() == [2.0, 2.8, 2.8, 2.8, 3.5, 3.5]
    assert np.ravel(best.columns["Scalars:scalars"]).tolist() == [2.0, 2.8, 2.8, 2.8, 2.8, 2.8]
    assert current.times["simulations"] == [5, 13, 19, 21, 24, 24]
    log = rrd["search/log"]
    texts = [t[0] for t in log.columns["TextLog:text"]]
    levels = dict(zip(texts, [t[0] for t in log.columns["TextLog:level"]], strict=True))
    assert levels["it 1: ACCEPTED 'm8' (improvement): paired improvement +0.8 over 3 seeds"] == "INFO"
    assert "it 2: ACCEPTED 'm9' (sideways): sideways move 1/3: equal to the current on average" in texts
    assert [t for t in texts if ": no move" in t] == ["it 3: no move: all 1 raced candidates dropped"]
    assert "start: 'random design 0' won the race among 2 random designs (mean 2 over 3 seeds)" in texts
    dropped = [t for t in texts if ": dropped '" in t]
    assert [t.split(" after")[0] for t in dropped] == [
        "it 0: dropped 'm4' [population]", "it 1: dropped 'm9' [invisible]", "it 3: dropped 'm11' [invisible]"]
    assert all("paired t-test" in t for t in dropped)
    assert "it 1: measured candidate 'm8' [visible]: mean 2.5 over 2/3 seeds (11 runs used)" in texts
    neighbourhood = [t for t in texts if t.startswith("it 1: 7 neighbours")][0]
    assert "3 visible, 1 duplicate, 1 noop, 1 invisible, 1 flat" in neighbourhood
    assert "raced: 'm8' [visible], 'm6' [visible], 'm9' [invisible]" in neighbourhood
    restart = "it 3: no progress (a new current better on fresh seeds)"
    assert [levels[t] for t in texts if t.startswith(restart)] == ["WARN"]
    assert "test: the start FSM scores 1.5 on 2 fresh seeds" in texts
    assert "test: the best FSM scores 2.25 on 2 fresh seeds" in texts
    assert texts[-1].startswith("search ended (budget): best 2.8 on the search seeds, 2.25 on fresh test seeds")
    result = rrd["search/result"].columns["TextDocument:text"][-1][0]
    assert fsm[8] in result and "| best | 2.8 | 2.25 |" in result and "| start | 2 | 1.5 |" in result

    # the layout opens on the story: search views on `simulations`, whole ranges, every entity in a view
    blueprint = load_blueprint(tmp_path / "s.rrd")
    assert blueprint.panels["time_panel"]["TimePanelBlueprint:timeline"] == ["simulations"]
    assert blueprint.panels["time_panel"]["TimePanelBlueprint:play_state"] == [3]  # following: opens at the end
    for path in shown_entities(rrd):
        assert blueprint.showing(path), f"{path} is in no view"
    for view in blueprint.views:
        if view.kind in ("TimeSeries", "StateTimeline"):
            assert view.properties["TimeAxis"]["TimeAxis:view_range"] == [{"start": None, "end": None}], view.name
    # each replay's arena and graph have rows on the search's timeline (its last step): no switch needed
    for k in range(4):
        for part in ("arena/robots", "arena/headings", "fsm"):
            assert rrd[f"search/accepted/{k}/{part}"].rows["simulations"] == 1
        assert any(v.kind == "2D" and v.shows(f"search/accepted/{k}/arena/robots") for v in blueprint.views)
        assert any(v.kind == "BarChart" and v.shows(f"search/accepted/{k}/summary/reward") for v in blueprint.views)
    scatter = next(v for v in blueprint.views if v.origin == "/search/estimate_vs_measured")
    assert scatter.properties["VisualBounds2D"]["VisualBounds2D:range"] == [
        {"x_range": list(SCATTER_BOUNDS[0]), "y_range": list(SCATTER_BOUNDS[1])}]  # fixed: no rescaling
    assert set(rrd["search/estimate_vs_measured/frame/legend"].static["Points2D:labels"]) >= {
        "this iteration", "earlier iterations"}
    log_view = next(v for v in blueprint.views if v.kind == "TextLog")  # room for the message body
    columns = log_view.properties["TextLogColumns"]["TextLogColumns:text_log_columns"]
    assert {"kind": 1, "visible": False} in columns  # the entity path column is hidden
    # best is drawn as a wide translucent band under the thin current line
    current_width = rrd["search/scores/current"].static["SeriesLines:widths"][0]
    assert rrd["search/scores/best"].static["SeriesLines:widths"][0] > 3 * current_width


def test_recorder_on_an_initial_fsm_an_oracle_and_a_pause(tmp_path):
    """The other start (--initial), the oracle's off-budget truths, and a --time-limit pause."""
    T, R = hand_trace().steps, hand_trace().robots
    other = FSM3.replace("--rwm0 5", "--rwm0 6")
    runs = []
    script = [
        {"event": "start", "version": 2, "seeds": [21, 22, 23],
         "config": {**CONFIG, "estimator": "oracle", "initial": FSM3, "steps": T, "robots": R}},
        {"event": "measure", "iteration": 0, "role": "initial", "fsm": FSM3, "label": "initial", "slot": "initial",
         "scores": [1.0, 2.0, 3.0], "mean": 2.0, "runs": 3, "new_runs": 3, "budget_used": 3},
        {"event": "neighbourhood", "iteration": 1, "ranker": "oracle", "rank_by": "ei", "chosen": [0],
         "slots": ["oracle"], "candidates": [{"fsm": other, "label": "m6", "evidence": "invisible", "truth": 2.5},
                                             {"fsm": FSM3, "label": "m5", "evidence": "visible", "truth": 1.5}]},
        {"event": "paused", "tests": [{"fsm": FSM3, "which": "start", "scores": [1.0, 1.0], "mean": 1.0},
                                      {"fsm": FSM3, "which": "best", "scores": [1.0, 1.0], "mean": 1.0}],
         "best_fsm": FSM3, "best_mean": 2.0, "best_test_mean": 1.0, "start_fsm": FSM3, "start_mean": 2.0,
         "start_test_mean": 1.0, "budget_used": 3, "test_runs_used": 2, "iterations": 1, "accepted": 0,
         "reason": "time limit", "estimator": "oracle"},
    ]
    rec = open_recording(tmp_path / "s.rrd")
    recorder = SearchRecorder(rec, simulate=lambda *a, **k: runs.append(a) or hand_trace())
    for event in script:
        recorder(event)
    close_recording(rec)
    assert runs == [(FSM3, "foraging", 21)]  # the initial FSM, replayed
    rrd = load_rrd(tmp_path / "s.rrd")
    assert np.ravel(rrd["search/scores/oracle"].columns["Scalars:scalars"]).tolist() == [2.5, 1.5]
    assert np.ravel(rrd["search/scores/current"].columns["Scalars:scalars"]).tolist() == [2.0, 2.0]
    texts = [t[0] for t in rrd["search/log"].columns["TextLog:text"]]
    assert "start: the given initial FSM" in texts[0]
    assert "raced: 'm6' [oracle]" in texts[-4]
    assert texts[-3:-1] == ["test: the start FSM scores 1 on 2 fresh seeds",
                            "test: the best FSM scores 1 on 2 fresh seeds"]
    assert texts[-1].startswith("paused by the time limit after 3 runs")
    assert "paused by the time limit" in rrd["search/result"].columns["TextDocument:text"][-1][0]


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
               "--runs", "3", "--steps", "40", "--robots", "5", "--seed", "3", "--population", "3",
               "--test-runs", "2", "--json"]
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


def test_an_empty_estimate_plot_says_why(tmp_path):
    """A search whose visible candidates never reach all seeds leaves the scatter empty: a note in the frame says
    why; a search with points has none (the note is static, as the frame: a finished file shows the end)."""
    options = ["search", "--mission", "aggregation", "--budget", "9", "--top-k", "2", "--neighbours", "4",
               "--runs", "3", "--steps", "40", "--robots", "5", "--seed", "3", "--population", "3",
               "--test-runs", "2", "--json", "--out", str(tmp_path / "s"), "--rrd", str(tmp_path / "s.rrd")]
    invoke(*options)
    rrd = load_rrd(tmp_path / "s.rrd")
    has_points = "search/estimate_vs_measured/plot/points" in rrd.entities
    note = rrd["search/estimate_vs_measured/frame/empty"].static.get("Points2D:labels")
    assert not has_points and note[0].startswith("no visible candidate raced to all seeds yet")  # this config: none
