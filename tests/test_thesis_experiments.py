"""The thesis-experiments pipeline (benchmarks/thesis_experiments.py): metrics against hand-computed values,
the pipeline end to end at a tiny scale, and resuming a killed experiment."""

from __future__ import annotations

import csv
import json
import math
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from benchmarks import thesis_experiments as te
from estimators import (
    conformal_stretch,
    interval_coverage,
    leave_one_group_out_coverage,
    mean_within_spearman,
    needed_stretch,
    nse,
    p_k,
    p_k_perfect,
    p_k_random,
)
from optimizer.experiments import make_targets
from sim import derive_seeds, run_job, run_many
from sim.errors import PfsmError
from sim.fsm import parse_fsm
from tests.rrd_reader import load_rrd

ELITE_947 = parse_fsm(te.ELITES["947"])


# -- metrics on fixed data ----------------------------------------------------------------------


def test_nse_by_hand():
    # (2 - 1)^2 / 2, J = 0: P^2, exact
    assert np.allclose(nse([2.0, 0.0, 4.0], [1.0, 3.0, 4.0]), [0.5, 9.0, 0.0])


def test_within_base_spearman_by_hand():
    # base a: P ranks (1, 3, 2) against (1, 2, 3): d = (0, 1, 1), rho = 1 - 6 * 2 / (3 * 8) = 0.5
    # base b: reversed, rho = -1; base c: measured all equal, undefined, left out
    measured = [1, 2, 3, 1, 2, 3, 5, 5]
    predicted = [1, 3, 2, 3, 2, 1, 1, 2]
    groups = ["a", "a", "a", "b", "b", "b", "c", "c"]
    mean, n = mean_within_spearman(measured, predicted, groups)
    assert n == 2 and mean == pytest.approx(-0.25)
    assert mean_within_spearman([1, 1], [1, 2], ["a", "a"]) == (pytest.approx(math.nan, nan_ok=True), 0)


def test_p_k_by_hand():
    j0, J, P = 10.0, [8.0, 12.0, 9.0, 11.0], [4.0, 1.0, 3.0, 2.0]  # ranked: 8, 9, 11, 12
    assert [p_k(j0, J, P, k) for k in (1, 2, 3, 4)] == pytest.approx([0.2, 0.1, -0.1, -0.2])
    assert p_k_perfect(j0, J, 1) == pytest.approx(-0.2)
    # random: E[max] over the 6 pairs of {8, 9, 11, 12} = (9 + 11 + 12 + 11 + 12 + 12) / 6 = 67 / 6
    assert p_k_random(j0, J, 2) == pytest.approx((10 - 67 / 6) / 10)
    assert p_k_random(j0, J, 1) == pytest.approx(0.0)


def test_interval_coverage_by_hand():
    measured, low, high = [1.0, 2.0, 3.0, 4.0], [0.0, 2.5, 2.0, math.nan], [1.5, 3.0, 2.9, math.nan]
    se = [0.0, 0.0, 0.1, 1.0]
    # the 4th has no interval; raw: only the 1st is inside
    assert interval_coverage(measured, low, high) == pytest.approx(1 / 3)
    # widened by 1.96 se: the 3rd reaches 2.9 + 0.196 >= 3
    assert interval_coverage(measured, low, high, se) == pytest.approx(2 / 3)
    assert math.isnan(interval_coverage([1.0], [math.nan], [math.nan]))


def test_conformal_stretch_by_hand():
    # predictions 10 with intervals [9, 12]: a distance above is measured against the upper side (2),
    # one below against the lower side (1); a zero-width side that misses needs inf
    measured, predicted = [10.5, 14.0, 7.0, 13.0, 10.0], [10.0] * 5
    low, high = [9.0, 9.0, 9.0, 10.0, 9.0], [12.0, 12.0, 12.0, 10.0, 12.0]
    need = needed_stretch(measured, predicted, low, high)
    assert need.tolist() == [0.25, 2.0, 3.0, math.inf, 0.0]
    # the measured mean's own noise: 1.96 * 0.5 of the 4.0 excess above is forgiven
    assert needed_stretch([14.0], [10.0], [9.0], [12.0], [0.5])[0] == pytest.approx((4 - 0.98) / 2)
    # a spread gives a zero-width side a width: 3 above a [10, 10] interval with spread 2 needs 1.5
    assert needed_stretch([13.0], [10.0], [10.0], [10.0], spread=[2.0])[0] == pytest.approx(1.5)
    # n = 4, level 0.5: the ceil(5 * 0.5) = 3rd smallest; too few targets for 0.95: inf
    assert conformal_stretch([3.0, 0.0, 2.0, 1.0], 0.5) == 2.0
    assert conformal_stretch([3.0, 0.0, 2.0, 1.0], 0.95) == math.inf


def test_leave_one_group_out_coverage_by_hand():
    # two bases of three targets; needed stretches a: 0, 1, 2 and b: 0, 0.5, 4 (intervals [9, 11] around 10)
    measured = [10.0, 11.0, 12.0, 10.0, 10.5, 14.0]
    predicted, low, high = [10.0] * 6, [9.0] * 6, [11.0] * 6
    groups = ["a"] * 3 + ["b"] * 3
    # level 0.5: base a is checked with b's factor (the 2nd smallest of 0, 0.5, 4 = 0.5): covers 0 only;
    # base b with a's factor (1): covers 0 and 0.5. 3 of 6; half-widths 0.5 x3 and 1 x3: median 0.75
    coverage, width = leave_one_group_out_coverage(measured, predicted, low, high, groups, level=0.5)
    assert coverage == pytest.approx(0.5) and width == pytest.approx(0.75)
    assert math.isnan(leave_one_group_out_coverage(measured, predicted, low, high, ["a"] * 6)[0])
    # a spread of 1 on every target of b widens its sides from 1 to 2 before the stretch: b needs 0, 0.25, 2;
    # a (spread 0) checked with b's factor (0.25) covers 0 only, half-width 0.25; b with a's factor (1) covers
    # 0 and 0.25, half-width 1 x (1 + 1) = 2. 3 of 6; median of 0.25 x3 and 2 x3: 1.125
    spread = [0.0] * 3 + [1.0] * 3
    assert needed_stretch(measured, predicted, low, high, spread=spread)[3:].tolist() == [0.0, 0.25, 2.0]
    coverage, width = leave_one_group_out_coverage(measured, predicted, low, high, groups, level=0.5, spread=spread)
    assert coverage == pytest.approx(0.5) and width == pytest.approx(1.125)


def _rows() -> list[dict]:
    """Two bases of 3 targets each, one estimator column filled, every other copying it."""
    data = [("a", 10.0, 8.0, 4.0, 7.0, 9.0, 0.5), ("a", 10.0, 12.0, 1.0, 11.0, 13.0, 0.5),
            ("a", 10.0, 9.0, 3.0, 9.5, 10.0, 0.5),
            ("b", 4.0, 2.0, 1.0, 1.0, 3.0, 0.1), ("b", 4.0, 6.0, 3.0, 2.0, 3.0, 0.1),
            ("b", 4.0, 5.0, 2.0, 4.0, 6.0, 0.1)]
    rows = []
    for base, j0, J, P, lo, hi, se in data:
        row = {"base": base, "base_mean": j0, "kind": "neighbourhood", "runs": 30, "measured_mean": J,
               "measured_se": se}
        for e in te.ESTIMATORS:
            row.update({f"{e}_pred": P, f"{e}_low": lo, f"{e}_high": hi, f"{e}_ess": 1.0})
        rows.append(row)
    return rows


def test_report_metrics_by_hand():
    rows = _rows()
    # base a: J (8, 12, 9) vs P (4, 1, 3): ranks (1, 3, 2) vs (3, 1, 2), d = (2, 2, 0): rho = 1 - 6 * 8 / 24 = -1
    # base b: J (2, 6, 5) vs P (1, 3, 2): ranks (1, 3, 2) vs (1, 3, 2): rho = 1
    assert te.spearman_table(rows)["neighbourhood"]["dwis"] == (pytest.approx(0.0), 2)
    # p_1: a: top by P is J = 8: (10 - 8) / 10 = 0.2; b: J = 6: (4 - 6) / 4 = -0.5; mean -0.15, se 0.35
    cells = te.p_k_table(rows)
    assert cells["dwis"][0][:2] == (pytest.approx(-0.15), pytest.approx(0.35))
    assert cells["perfect"][0][0] == pytest.approx(((10 - 12) / 10 + (4 - 6) / 4) / 2)
    assert cells["dwis"][3][2] == 0  # k = 4 > N = 3: left out
    # coverage raw: a: 8 in [7, 9], 12 in [11, 13], 9 in [9.5, 10] no; b: 2 in [1, 3], 6 not in [2, 3], 5 in [4, 6]
    assert te.coverage(rows, "dwis", widened=False) == pytest.approx(4 / 6)
    # widened: 9 >= 9.5 - 1.96 * 0.5; 6 > 3 + 0.196 still out
    assert te.coverage(rows, "dwis", widened=True) == pytest.approx(5 / 6)
    # NSE: (8-4)^2/8 = 2, (12-1)^2/12, (9-3)^2/9 = 4, (2-1)^2/2, (6-3)^2/6 = 1.5, (5-2)^2/5 = 1.8
    assert te.nse_median(rows, "dwis") == pytest.approx((1.8 + 2.0) / 2)


def test_operator_gains_rank_what_importance_sampling_cannot_see_cross_fitted_by_hand():
    # two bases; dwis sees nothing of base a's "beh" targets (prediction = base mean) but sees its "tr" target
    def row(base, j0, label, measured, pred):
        return {"base": base, "base_mean": j0, "label": f"{label}: x", "measured_mean": measured,
                **{f"{e}_pred": pred for e in te.ESTIMATORS}}

    rows = [row("a", 10.0, "beh", 12.0, 10.0), row("a", 10.0, "tr", 9.0, 10.5), row("a", 10.0, "new", 8.0, 10.0),
            row("b", 20.0, "beh", 10.0, 20.0), row("b", 20.0, "beh", 30.0, 19.0), row("b", 20.0, "tr", 16.0, 20.0)]
    P = te.operator_gain_predictions(rows, "dwis")
    # a/beh: base b's beh gains (-0.5, +0.5) average 0 -> 10; a/tr visible: its prediction; a/new: no other
    # base has it -> the base's mean. b/beh invisible: a's beh gain +0.2 -> 24; b/beh visible: 19; b/tr: a's tr
    # gain -0.1 -> 18 (its own target's measurement never ranks it)
    assert P.tolist() == pytest.approx([10.0, 10.5, 10.0, 24.0, 19.0, 18.0])
    # the same base in two replicates (base_name): its other neighbourhood is left out of its gains
    twice = [{**r, "base": f"{r['base']}@{i}", "base_name": r["base"]} for i in (0, 1) for r in rows]
    assert te.operator_gain_predictions(twice, "dwis").tolist() == pytest.approx(P.tolist() * 2)
    per = te.p_k_by_neighbourhood(rows, (1,))
    assert per[1]["dwis+op"] == pytest.approx([(20 - 10) / 20])  # b: 24 (J 10) ranks first; dwis takes 20s (ties)


def test_the_is_visible_oracle_by_hand():
    # j0 = 10; dwis predicts the base's mean for target 0 (invisible to IS, and the best: J = 12), 9.5 and 10.5
    # for the others. The oracle ranks the visible ones by J (9, 11) and the invisible one at 10: order 2, 0, 1
    rows = [{"base": "a", "base_mean": 10.0, "kind": "neighbourhood", "measured_mean": j, "measured_se": 0.1,
             **{f"{e}_pred": p for e in te.ESTIMATORS}} for j, p in ((12.0, 10.0), (9.0, 9.5), (11.0, 10.5))]
    assert te.invisible_to_is(rows).tolist() == [True, False, False]
    per = te.p_k_by_neighbourhood(rows, (1, 2, 3))[0]
    assert per["visible"] == pytest.approx([(10 - 11) / 10, (10 - 12) / 10, (10 - 12) / 10])
    assert per["perfect"] == pytest.approx([-0.2, -0.2, -0.2])
    assert te.best_invisible(rows) == (1, 1)
    sentence = te.visible_sentence(rows, te.p_k_table(rows), k=1)
    assert "the best neighbour is invisible in 1 of 1 neighbourhoods" in sentence


def test_the_targets_section_says_when_the_noise_hides_what_a_target_asks():
    rows = [{**r, "kind": kind} for r in _rows() for kind in ("params-mild", "removal")]
    # dwis ranks base a backwards and base b right: within-base Spearman 0; standard errors of 0.5 and 0.1 against
    # spreads of 2 and 4 leave a ceiling near 1 (0.99), so the estimators fall short, not the measurements
    lines = te.target_lines(rows, "foraging", "prediction")
    # over two bases (rho -1 and 1) a resampled mean is -1, 0 or 1: the interval is [-1, 1], the target unresolved
    assert lines[0] == ("- params-mild, within-base Spearman at least 0.85: best naive (0.00) [-1.00, 1.00], dwis "
                        "0.00 [-1.00, 1.00]; ceiling 0.98; not resolved: 0.85 short (0.98 below the ceiling), but the "
                        "95% interval over the bases [-1.00, 1.00] holds the target; the ceiling is above the target, "
                        "so the estimators fall short, not the measurements.")
    both_right = [{**r, "dwis_pred": r["measured_mean"]} for r in rows]
    assert "best dwis (1.00) [1.00, 1.00]" in te.target_lines(both_right, "foraging", "prediction")[0]
    assert te.target_lines(both_right, "foraging", "prediction")[0].endswith("met (the 95% interval over the bases "
                                                                            "[1.00, 1.00]).")
    both_wrong = [{**r, **{f"{e}_pred": -r["measured_mean"] for e in te.ESTIMATORS}} for r in rows]
    assert ("missed, 1.85 short (1.98 below the ceiling): the 95% interval over the bases [-1.00, -1.00] lies below "
            "the target") in te.target_lines(both_wrong, "foraging", "prediction")[0]
    noisy = [{**r, "measured_se": 100.0} for r in rows]  # noise beyond every spread: ceiling 0 on any number of runs
    assert te.target_lines(noisy, "shelter", "prediction")[0].endswith(
        "ceiling 0.00; not resolved: 0.50 short (0.00 below the ceiling), but the 95% interval over the bases "
        "[-1.00, 1.00] holds the target; the ceiling is below the target too: with these "
        "measurements not even the true means would be seen to meet it (not even at 1920 runs per target: on 2 of 2 "
        "bases the targets' measured spread is within their noise, so the ceiling takes their true means as equal).")
    # noise about the spread: the ceiling is below 0.85 on 30 runs, and the words say how many runs would reach it
    close = [{**r, "measured_se": 1.5} for r in rows]
    assert te.spearman_ceiling(close, "params-mild") < 0.85
    runs = te.runs_to_reach(close, "params-mild", 0.85)
    assert runs in (60, 120, 240, 480, 960, 1920)
    assert te.spearman_ceiling(close, "params-mild", runs / 30) >= 0.85 > te.spearman_ceiling(close, "params-mild",
                                                                                           runs / 60)
    assert f"(the ceiling reaches 0.85 at {runs} runs per target)" in te.target_lines(close, "foraging",
                                                                                      "prediction")[0]
    neighbours = [{**r, "label": "vary_params: state 0"} for r in _rows()]
    # p_3 of 3 neighbours takes them all: every ranking is the perfect one, no way from random to perfect to go
    (coverage,) = te.target_lines(neighbours, "foraging", "local-search")
    assert coverage.startswith("- Interval coverage 90%-97%, dwis, bootstrap (widened) -> calibrated by "
                               "disagreement (leave one base out): params 83 -> ")


def test_transition_targets_change_only_transitions():
    traces = run_many(ELITE_947, "foraging", derive_seeds(0, 2), steps=80, robots=6)
    targets = make_targets(ELITE_947, traces, "transition", 6, np.random.default_rng(0))
    assert len(targets) == 6
    for t in targets:
        assert [(s.behaviour, s.param) for s in t.fsm.states] == [(s.behaviour, s.param) for s in ELITE_947.states]
        assert t.state_map == (0, 1, 2)
        assert t.fsm != ELITE_947


# -- the pipeline -------------------------------------------------------------------------------


class Counting:
    """A simulate function that counts its calls and, with `fail_after`, dies like a killed process."""

    def __init__(self, fail_after: int | None = None) -> None:
        self.calls, self.fail_after = 0, fail_after

    def __call__(self, job):
        if self.fail_after is not None and self.calls == self.fail_after:
            raise KeyboardInterrupt("killed")
        self.calls += 1
        return run_job(job)


def _argv(tmp: Path, experiment: str = "prediction", *extra: str) -> list[str]:
    return ["--scale", "tiny", "--mission", "foraging", "--experiment", experiment, "--workers", "1", "--bases", "1",
            "--runs-dir", str(tmp / "runs"), "--search-records", str(tmp / "no-searches.jsonl"), "--out",
            str(tmp / "out" / experiment), *extra]


def _refuse(job):
    raise AssertionError(f"simulated {job}")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("thesis")
    sim = Counting()
    report = te.main(_argv(tmp), simulate=sim)
    return tmp, report, sim.calls


def _num(value: str) -> float:
    return float(value) if value not in ("", "nan") else math.nan


def _read_csv(path: Path) -> list[dict]:
    with open(path) as fh:
        return list(csv.DictReader(fh))


def test_prediction_end_to_end(tiny):
    tmp, report, calls = tiny
    out = report.parent
    plan = json.loads((tmp / "runs/tiny/foraging/targets-prediction.json").read_text())
    (base,) = plan["bases"]
    assert base["name"] == "455" and base["n_states"] == 5
    assert calls == te.SCALES["tiny"].runs * (1 + len(base["targets"]))  # every run once
    rows = _read_csv(out / "results.csv")
    assert len(rows) == len(base["targets"])
    kinds = [r["kind"] for r in rows]
    assert set(kinds) == set(te.KINDS["prediction"]) and kinds.count("removal") == 5
    assert all(1 <= kinds.count(k) <= 4 for k in ("params-mild", "behaviour", "transition"))
    columns = set(rows[0])
    assert {"base", "target", "kind", "label", "measured_mean", "measured_std", "measured_se", "target_fsm"} <= columns
    for e in te.ESTIMATORS:
        assert {f"{e}_pred", f"{e}_low", f"{e}_high", f"{e}_ess"} <= columns
    for r in rows:  # a finite prediction and interval
        assert math.isfinite(float(r["dwis_pred"])) and float(r["dwis_low"]) <= float(r["dwis_high"])
        assert r["target_fsm"] in {t["fsm"] for t in base["targets"]}
    assert float(rows[0]["measured_std"]) == pytest.approx(float(rows[0]["measured_se"]) * math.sqrt(3), rel=1e-4)
    text = report.read_text()
    figures = sorted(p.name for p in out.glob("*.png"))
    assert figures == sorted(["nse_boxplot.png"] + [f"scatter_{k}.png" for k in te.KINDS["prediction"]])
    assert "(plan.json)" in text
    for name in figures + ["results.csv"]:
        assert f"({name})" in text and (out / name).stat().st_size > 1000
        if name.endswith(".png"):
            assert (out / name).read_bytes()[:4] == b"\x89PNG"
    for heading in ("Ranking within a base: Spearman", "NSE medians", "Interval coverage", "Calibrated intervals",
                    "Scaled by disagreement", "with the thesis", "Against the issue's targets"):
        assert heading in text
    # every target the issue sets for this mission's prediction report has a verdict beside its noise ceiling
    targets = text[text.index("## Against the issue's targets"):text.index("## Comparison with the thesis")]
    for kind in te.SPEARMAN_TARGETS["foraging"]:
        assert f"- {kind}, within-base Spearman at least" in targets
    assert targets.count("ceiling") >= 2 and "Interval coverage 90%-97%" in targets
    assert "| signal/noise | ceiling |" in text
    assert "thesis_experiments.py --scale tiny" in text and "3 runs x 400 steps x 6 robots" in text
    assert "| params-mild |" in text and "| removal |" in text
    rrd = load_rrd(out / "report.rrd")  # one scatter per kind and estimator, one NSE bar per estimator
    for kind in te.KINDS["prediction"]:
        sel = [r for r in rows if r["kind"] == kind]
        points = rrd[f"report/scatter/{kind}/naive/plot/points"].static["Points2D:positions"]
        assert len(points) == len(sel)
        bars = rrd[f"report/nse/{kind}"].static["BarChart:values"][0]
        assert len(np.ravel(bars["buffer"])) == len(te.ESTIMATORS)


def _run(tmp: Path, simulate):
    """The experiment without its report (figures take seconds)."""
    return te.run_experiment("prediction", "foraging", te.SCALES["tiny"], tmp / "runs/tiny/foraging", workers=1,
                             simulate=simulate, max_bases=1, search_records=tmp / "no-searches.jsonl")


def test_a_second_report_simulates_nothing(tiny):
    tmp, report, _ = tiny
    _, _, session = _run(tmp, _refuse)  # a plain rerun: everything is in the store
    assert session["simulated"] == 0
    before = (report.parent / "results.csv").read_text()
    te.main(_argv(tmp, "prediction", "--report-only"))
    assert (report.parent / "results.csv").read_text() == before  # the same estimates (fixed bootstrap seed)
    sessions = (tmp / "runs/tiny/foraging/sessions-prediction.jsonl").read_text().splitlines()
    assert [json.loads(s)["simulated"] > 0 for s in sessions] == [True, False]
    assert "2 session(s)" in report.read_text()


def test_simulate_only_then_report_only_is_the_same_report(tiny, tmp_path):
    tmp, report, total = tiny
    sim = Counting()
    log = te.main(_argv(tmp_path, "prediction", "--simulate-only"), simulate=sim)
    assert sim.calls == total and not (tmp_path / "out").exists()  # every run, and no report
    assert [json.loads(s)["simulated"] for s in log.read_text().splitlines()] == [total]
    later = te.main(_argv(tmp_path, "prediction", "--report-only"))
    assert (later.parent / "results.csv").read_text() == (report.parent / "results.csv").read_text()
    assert "2 session(s)" in later.read_text()  # the simulation's machine time is in the report
    with pytest.raises(PfsmError, match="cannot go with"):
        te.main(_argv(tmp_path, "prediction", "--simulate-only", "--report-only"))


def test_report_only_refuses_missing_runs(tmp_path):
    with pytest.raises(PfsmError, match="without --report-only"):
        te.main(_argv(tmp_path, "prediction", "--report-only"))


def test_an_experiment_interrupted_in_the_base_runs_resumes_without_redoing_runs(tiny, tmp_path):
    _, _, total = tiny
    with pytest.raises(KeyboardInterrupt):
        _run(tmp_path, Counting(fail_after=2))  # the base has 3 runs: killed before the targets were built
    resumed = Counting()
    _, results, session = _run(tmp_path, resumed)
    assert resumed.calls == session["simulated"] == total - 2
    assert sum(len(r.targets) for r in results) == total // te.SCALES["tiny"].runs - 1
    # the same targets as the uninterrupted experiment (deterministic given the seed)
    tiny_plan = json.loads((tiny[0] / "runs/tiny/foraging/targets-prediction.json").read_text())
    assert json.loads((tmp_path / "runs/tiny/foraging/targets-prediction.json").read_text()) == tiny_plan


def test_a_sigkilled_experiment_resumes_without_redoing_runs(tiny, tmp_path):
    _, _, total = tiny
    scores = tmp_path / "runs/tiny/foraging/scores.jsonl"
    proc = subprocess.Popen([sys.executable, str(Path(te.__file__)), *_argv(tmp_path)], stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 120
        while time.time() < deadline and proc.poll() is None:  # wait until some target runs are stored
            if scores.exists() and len(scores.read_text().splitlines()) >= 10:
                break
            time.sleep(0.05)
        assert proc.poll() is None, "the experiment ended before it could be killed"
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.wait()
    assert (tmp_path / "runs/tiny/foraging/targets-prediction.json").exists()
    done = {(r["key"], r["seed"]) for r in map(json.loads, scores.read_text().splitlines()[:-1])}
    resumed = Counting()
    _run(tmp_path, resumed)
    # every run stored before the kill is reused (the last score line may be cut; its trace, if any, is reused)
    assert total - len(done) - 1 <= resumed.calls <= total - len(done)
    assert len(done) >= 9 and resumed.calls < total
    # the same targets as the uninterrupted experiment (deterministic given the seed)
    tiny_plan = json.loads((tiny[0] / "runs/tiny/foraging/targets-prediction.json").read_text())
    assert json.loads((tmp_path / "runs/tiny/foraging/targets-prediction.json").read_text()) == tiny_plan


def test_another_configuration_needs_another_run_directory(tiny):
    tmp, _, _ = tiny
    with pytest.raises(PfsmError, match="another run directory"):
        te.main([*_argv(tmp), "--bases", "2"], simulate=_refuse)  # the last --bases counts


def test_calibration_groups_are_kinds_or_operator_families():
    assert te.calibration_group({"kind": "removal", "label": "remove_state: remove state 1"}) == "removal"
    neighbour = {"kind": "neighbourhood"}
    assert te.calibration_group({**neighbour, "label": "change_behaviour_param: state 0: rwm 3"}) == "behaviour"
    assert te.calibration_group({**neighbour, "label": "remove_state: remove state 2"}) == "removal"
    assert te.calibration_group({**neighbour, "label": "change_condition: transition 0 of state 1"}) == "transition"
    assert set(te.OPERATOR_FAMILY.values()) < set(te.FAMILIES)


def test_local_search_end_to_end(tiny):
    tmp, _, _ = tiny
    sim = Counting()
    report = te.main(_argv(tmp, "local-search"), simulate=sim)
    n = te.SCALES["tiny"].neighbours
    runs = tmp / "runs/tiny/foraging"
    measured = {t["fsm"] for t in json.loads((runs / "targets-prediction.json").read_text())["bases"][0]["targets"]}
    (base,) = json.loads((runs / "targets-local-search.json").read_text())["bases"]
    new = {t["fsm"] for t in base["targets"]} - measured
    # the base's runs, and any neighbour that was a prediction target, come from the shared store
    assert len(base["targets"]) == n and sim.calls == len(new) * te.SCALES["tiny"].runs
    rows = _read_csv(report.parent / "results.csv")
    assert len(rows) == n and {r["kind"] for r in rows} == {"neighbourhood"}
    text = report.read_text()
    assert "(p_k.png)" in text and (report.parent / "p_k.png").exists()
    assert "| random |" in text and "| perfect |" in text
    assert all(f"| {n} |" in text for n in te.OPERATOR_RANKINGS) and "The operator rankings (dwis+op" in text
    assert "a ranking by the true means (the oracle)" in text and "- p_3(8) at least 50% of the way" in text
    # the calibrated intervals are per operator family: one row per family present, in both tables
    calibrated = text[text.index("## Calibrated intervals"):text.index("For scale")]
    families = {te.calibration_group(r) for r in rows}
    assert families <= set(te.FAMILIES) and "| neighbourhood |" not in calibrated
    assert all(calibrated.count(f"| {f} |") == 2 for f in families)
    # the recording holds the report and its figures' data: p_k curves as the table computes them
    rrd = load_rrd(report.parent / "report.rrd")
    assert rrd.application_ids == ["pfsm-report"] and rrd.blueprints >= 1
    assert rrd["report/text"].static["TextDocument:text"] == [text]
    table = te.p_k_table([{**r, **{k: _num(v) for k, v in r.items() if k.endswith(("_mean", "_pred"))}}
                          for r in rows])
    for name in ("dwis", "random", "perfect"):
        curve = rrd[f"report/p_k/{name}"]
        assert curve.times["k"] == [1, 2, 3, 4]
        assert np.allclose(np.ravel(curve.columns["Scalars:scalars"]), [c[0] for c in table[name]], rtol=1e-4)
    points = rrd["report/scatter/neighbourhood/dwis/plot/points"].static["Points2D:positions"]
    assert np.allclose(points, [(_num(r["measured_mean"]), _num(r["dwis_pred"])) for r in rows], rtol=1e-4)


def test_a_report_is_rebuilt_from_what_it_publishes(tiny, tmp_path):
    """results.csv, plan.json and sessions.jsonl rebuild report, figures and recording; no run directory."""
    tmp, report, _ = tiny
    out = tmp_path / "copy"
    shutil.copytree(report.parent, out)  # only the report folder: no run directory
    for png in out.glob("*.png"):
        png.unlink()
    (out / "report.md").unlink()
    argv = ["--scale", "tiny", "--mission", "foraging", "--experiment", "prediction", "--out", str(out),
            "--runs-dir", str(tmp_path / "none")]
    te.main([*argv, "--from-csv"], simulate=_refuse)
    assert sorted(p.name for p in out.glob("*.png")) == sorted(p.name for p in report.parent.glob("*.png"))
    rebuilt, original = (p.read_text().splitlines() for p in (out / "report.md", report))
    assert len(rebuilt) == len(original)
    assert [i for i, (a, b) in enumerate(zip(rebuilt, original, strict=True)) if a != b] == [4]  # the command
    assert rebuilt[4].endswith("--from-csv")
    rows = te.read_csv(out / "results.csv")
    assert rows[0]["kind"] in te.KINDS["prediction"] and isinstance(rows[0]["dwis_pred"], float)
    assert isinstance(rows[0]["base"], str)
    with pytest.raises(PfsmError, match="not local-search in foraging"):
        te.main([*argv[:4], "--experiment", "local-search", *argv[6:], "--from-csv"], simulate=_refuse)
    (out / te.SESSIONS).unlink()
    with pytest.raises(PfsmError, match="lacks sessions.jsonl"):
        te.main([*argv, "--from-csv"], simulate=_refuse)


def test_an_elite_outside_the_design_space_gets_every_kind_of_target():
    elite = parse_fsm(te.ELITES["615"])  # state 2 is unreachable: not a valid design, the thesis mutates it anyway
    traces = run_many(elite, "foraging", derive_seeds(0, 2), steps=80, robots=6)
    for kind in ("params-mild", "behaviour", "transition"):
        targets = make_targets(elite, traces, kind, 4, np.random.default_rng(0))
        assert len(targets) == 4 and all(t.state_map == (0, 1, 2, 3) for t in targets)
    for t in make_targets(elite, traces, "params-mild", 4, np.random.default_rng(0)):  # only parameters change
        assert [[(tr.target, tr.condition) for tr in s.transitions] for s in t.fsm.states] == \
               [[(tr.target, tr.condition) for tr in s.transitions] for s in elite.states]


def test_a_published_plan_repeats_the_report_in_a_fresh_checkout(tiny, tmp_path):
    """The report's plan.json holds its bases and targets; without a run directory the experiment takes them."""
    tmp, report, _ = tiny
    published = json.loads((report.parent / "plan.json").read_text())
    assert published == json.loads((tmp / "runs/tiny/foraging/targets-prediction.json").read_text())
    published["bases"][0]["targets"] = published["bases"][0]["targets"][:2]  # a plan this run would not build
    out = tmp_path / "out" / "prediction"
    out.mkdir(parents=True)
    (out / "plan.json").write_text(json.dumps(published))
    te.main(_argv(tmp_path, "prediction"), simulate=Counting())  # a fresh run directory
    assert len(_read_csv(out / "results.csv")) == 2


def test_search_bases_come_from_the_committed_search_records(tmp_path):
    """Final bests first (by test score), then the best each search held at its checkpoint before."""
    records = tmp_path / "searches.jsonl"
    lines = [{"scenario": "shelter-random", "arm": "default", "seed": 0, "checkpoints": [10, 20, 30],
              "test_curve": [1.0, 2.0, 5.0], "trajectory": [[0, "A"], [15, "B"], [25, "C"]]},
             {"scenario": "shelter-random", "arm": "random", "seed": 1, "checkpoints": [10, 20, 30],
              "test_curve": [4.0, 4.0, 4.0], "trajectory": [[5, "D"]]},
             {"scenario": "shelter-random", "arm": "irace", "seed": 0, "checkpoints": [10, 20, 30],
              "test_curve": [9.0, 9.0, 9.0], "trajectory": [[5, "E"]]},
             {"scenario": "aggregation-random", "arm": "default", "seed": 0, "checkpoints": [10, 20, 30],
              "test_curve": [9.0, 9.0, 9.0], "trajectory": [[5, "F"]]}]
    records.write_text("".join(json.dumps(r) + "\n" for r in lines))
    assert te.search_bests("shelter", records) == [("default-seed-0", "C", 5.0), ("random-seed-1", "D", 4.0),
                                                   ("default-seed-0-earlier", "B", 2.0)]
    assert te.search_bests("shelter", tmp_path / "missing.jsonl") == []


def test_way_to_perfect_at_k_3():
    table = {"random": [(0, 0, 1)] * 2 + [(0.2, 0.0, 10)], "perfect": [(0, 0, 1)] * 2 + [(-0.2, 0.0, 10)],
             "dwis": [(0, 0, 1)] * 2 + [(0.1, 0.0, 10)], "dawis": [(0, 0, 1)] * 2 + [(-0.2, 0.0, 10)]}
    assert te.way_to_perfect(table, "dwis") == pytest.approx(0.25)
    assert te.way_to_perfect(table, "dawis") == pytest.approx(1.0)
    assert te.way_to_perfect(table, "random") == 0.0


def test_the_words_call_close_correlations_even():
    from benchmarks.thesis_experiments import SPEARMAN_TIE, _compare

    assert _compare(0.05, 0.04, "beats", "loses", SPEARMAN_TIE, "ties") == "ties"
    assert _compare(0.30, 0.04, "beats", "loses", SPEARMAN_TIE, "ties") == "beats"
    assert _compare(0.04, 0.30, "beats", "loses", SPEARMAN_TIE, "ties") == "loses"
    assert _compare(0.05, 0.04, "beats", "loses") == "beats"  # no margin asked: the sign decides
    assert _compare(float("nan"), 0.04, "beats", "loses") == "undefined here"


def test_the_best_ranking_says_when_it_rests_on_fewer_bases():
    from benchmarks.thesis_experiments import ESTIMATORS, _best_ranking

    table = {e: (float("nan"), 0) for e in ESTIMATORS} | {"wis": (0.29, 3), "dwis": (0.04, 8)}
    assert _best_ranking(table) == "wis (0.29, on 3 of 8 bases)"
    assert _best_ranking(table | {"dwis": (0.5, 8)}) == "dwis (0.50)"


def test_the_split_half_check_by_hand():
    from benchmarks.analyses.noise_ceiling_check import split_half

    rng = np.random.default_rng(0)
    exact = np.repeat([[1.0], [2.0], [3.0]], 30, axis=1)  # no noise: either half ranks the targets as the other
    assert split_half(exact, rng) == (1.0, 1.0)
    noise = rng.standard_normal((4, 30))  # one true mean: nothing to rank, in the runs or in the model
    observed, model = split_half(noise, rng)
    assert abs(model) < 0.35 and abs(observed) < 0.35
