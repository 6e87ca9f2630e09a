"""The search benchmark's best-so-far curve follows the search's own best, not the luckiest race mean."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.search_efficiency import search_trajectory
from optimizer import SearchConfig, search
from sim.fsm import emit_fsm, parse_fsm

# tiny but real (as tests/test_search.py's SMALL), long enough for improvements, sideways moves and restarts
TINY = dict(mission="aggregation", top_k=3, neighbours=8, runs=4, steps=60, robots=6, estimator="dwis",
            population=4, test_runs=0, patience=2, restart_designs=2)


def canonical(text: str) -> str:
    return emit_fsm(parse_fsm(text), with_id=False)


@pytest.mark.parametrize(("seed", "finalists"), [(5, 0), (6, 0), (7, 0), (5, 2)])
def test_the_curve_ends_on_the_fsm_the_search_returns(tmp_path, seed, finalists):
    result = search(SearchConfig(**TINY, budget=160, seed=seed, finalists=finalists), tmp_path)
    points = search_trajectory(tmp_path)
    assert canonical(points[-1][1]) == canonical(result.best_fsm)
    old = tmp_path / "old"  # a log from before the search logged its `best`: replayed from the moves
    old.mkdir()
    lines = (tmp_path / "events.jsonl").read_text().splitlines()
    (old / "events.jsonl").write_text("".join(line + "\n" for line in lines if '"event": "best"' not in line))
    assert search_trajectory(old) == points
    assert canonical(points[0][1]) == canonical(result.start_fsm)
    used = [u for u, _ in points]
    assert used == sorted(used) and used[-1] <= result.budget_used


def test_the_report_keeps_a_search_whose_run_directory_is_gone(tmp_path, monkeypatch):
    """The tables come from the committed per-search records: a fresh checkout (no run directories) rebuilds
    them, and a record is rewritten only when its search changed."""
    import benchmarks.search_efficiency as se

    records = tmp_path / "searches.jsonl"
    monkeypatch.setattr(se, "records_path", lambda scale_name: records)
    monkeypatch.setattr(se, "_plot", lambda figure, path: None)
    scale = se.Scale(60, 6, 4, 3, (se.Scenario("tiny", "aggregation", 80, 2, ("default",)),))
    points = se.checkpoints(80)
    store = se.SearchRecords(records)
    store.put("tiny", "default", 0, [(4, "A"), (40, "B")], points, [0.1] * 4 + [0.3] * 4, wall_s=12.0)
    store.put("tiny", "default", 0, [(4, "A"), (40, "B")], points, [0.1] * 4 + [0.3] * 4)  # unchanged: kept
    assert len(records.read_text().splitlines()) == 1
    assert se.SearchRecords(records).get("tiny", "default", 0)["wall_s"] == 12
    text = se.report("tiny", scale, tmp_path / "runs", None, {}, "cmd")  # no run directory at all
    row = next(line for line in text.splitlines() if line.startswith("default"))
    assert " 1/2 " in row and row.endswith("0.300 [0.300, 0.300]")
    assert "#   tiny default seed 0: 12\n" in text  # wall times come from the records, not from logs
    store.put("tiny", "default", 1, [(4, "A")], points, [0.2] * 8, wall_s=30.4, resumed=True)
    store.put("tiny", "default", 1, [(4, "A")], points, [0.2] * 8)  # read again later: the flag stays
    assert len(records.read_text().splitlines()) == 2
    text = se.report("tiny", scale, tmp_path / "runs", None, {}, "cmd")
    assert "#   tiny default seed 1: >=30\n" in text and "#   tiny default seed 0: 12\n" in text


def test_the_report_counts_seeds_beyond_the_scenarios_own(tmp_path, monkeypatch):
    """A search seed past the scenario's count (`--seeds`) is read from the records and counted."""
    import benchmarks.search_efficiency as se

    records = tmp_path / "searches.jsonl"
    monkeypatch.setattr(se, "records_path", lambda scale_name: records)
    monkeypatch.setattr(se, "_plot", lambda figure, path: None)
    scale = se.Scale(60, 6, 4, 3, (se.Scenario("tiny", "aggregation", 80, 2, ("default",)),))
    store = se.SearchRecords(records)
    for seed in (0, 1, 3):
        store.put("tiny", "default", seed, [(4, "A")], se.checkpoints(80), [0.1 * (seed + 1)] * 8)
    row = next(line for line in se.report("tiny", scale, tmp_path / "runs", None, {}, "cmd").splitlines()
               if line.startswith("default"))
    assert " 3/4 " in row and row.endswith("0.200 [0.100, 0.400]")


def test_paired_worse_aligns_seeds_and_calls_worse_only_when_every_pair_says_so():
    import benchmarks.search_efficiency as se

    points = [1, 2]
    seeds = [0, 1, 2, 3, 4, 5]
    a = np.array([[s, 10.0 + s] for s in seeds], dtype=float)  # below b at checkpoint 1 on every seed
    b_rows = {s: [s + 1.0, 10.0 + s + (1 if s % 2 else -1)] for s in seeds}  # checkpoint 2: 3 up, 3 down
    order = seeds[::-1]  # b's rows in another seed order: pairing must follow the seeds, not the rows
    b = np.array([b_rows[s] for s in order])
    text = se.paired_worse((points, a), (points, b), seeds, order)
    assert text.startswith("paired over 6 seeds: below on 3 at the end")
    assert text.endswith("worse at 5% at 1")  # 6 of 6 below: exact one-sided p = 1/64
    assert "too few" in se.paired_worse((points, a[:2]), (points, b[:2]), [0, 1], [5, 4])
    same = se.paired_worse((points, a), (points, a), seeds, seeds)
    assert "p = 1.00" in same and same.endswith("no checkpoint")


def test_ranking_probe_rules_and_pick_value_on_a_hand_made_neighbourhood():
    from benchmarks.analyses.ranking_probe import pick_value, random_rule, ranked_then_random_rule, split_rule

    # 3 visible (deltas 3, 1, 2; p_improve 0.1, 0.9, 0.9: a tie the search breaks by delta), 2 invisible, 1 twin
    cands = [{"evidence": "visible", "delta": 3.0, "p_improve": 0.1}, {"evidence": "visible", "delta": 1.0,
                                                                          "p_improve": 0.9},
             {"evidence": "visible", "delta": 2.0, "p_improve": 0.9}, {"evidence": "invisible"},
             {"evidence": "flat"}, {"evidence": "twin"}]
    rng = np.random.default_rng(0)
    assert split_rule("estimate", 4)(cands, rng)[:2] == [0, 2]  # 2 ranked slots (6 - 4), then the invisible pool
    assert sorted(split_rule("estimate", 4)(cands, rng)) == [0, 1, 2, 3, 4]  # a short invisible pool leaves slots
    picks = split_rule("p-improve", 0)(cands, rng)  # every slot ranked; the visible pool runs out at 3
    assert picks[:3] == [2, 1, 0] and sorted(picks[3:]) == [3, 4]
    assert split_rule("p-improve+-estimate", 0)(cands, rng)[:3] == [2, 1, 0]  # turns: p-improve, then lowest delta
    assert split_rule("|estimate|", 0)(cands, rng)[:3] == [0, 2, 1]
    assert sorted(split_rule("estimate", 2, top_half=True)(cands, rng)) == [0, 3, 4]  # median 2: only delta 3
    picks = ranked_then_random_rule("p-improve")(cands, rng)
    assert picks[:2] == [2, 1] and sorted(picks) == [0, 1, 2, 3, 4]
    assert sorted(random_rule(cands, rng)) == [0, 1, 2, 3, 4]
    # the pick best on the first half counts with its second-half gain, only if it improved on the first
    gains_a, gains_b = np.array([1.0, 3.0, -1.0]), np.array([5.0, -2.0, 9.0])
    assert pick_value([0, 1, 2], gains_a, gains_b) == -2.0
    assert pick_value([2], gains_a, gains_b) == 0.0
    assert pick_value([], gains_a, gains_b) == 0.0


def test_mann_whitney_critical_values_are_the_tables():
    import benchmarks.search_efficiency as se

    # two-sided 5% critical values of U from the standard tables
    assert se.mann_whitney_critical(10, 10) == 23
    assert se.mann_whitney_critical(5, 5) == 2
    assert se.mann_whitney_critical(5, 10) == 8
    assert se.mann_whitney_critical(3, 3) is None  # P(U = 0) = 1/20 > 2.5 %: no interval


def test_shift_interval_by_hand():
    import benchmarks.search_efficiency as se

    a, b = np.array([10.0, 11, 12, 13, 14]), np.array([0.0, 1, 2, 3, 4])
    # pairwise differences 10 + (i - j), i, j in 0..4: 6 (once) ... 14 (once); median 10; with U critical 2
    # the interval runs from the 3rd smallest difference (7) to the 3rd largest (13)
    assert se.shift_interval(a, b) == (10.0, 7.0, 13.0)
    assert se.shift_interval(b, a) == (-10.0, -13.0, -7.0)
    hl, low, high = se.shift_interval(a[:3], b[:3])
    assert hl == 10.0 and (low, high) == (-np.inf, np.inf)
    points = [500, 1000]
    words = se._shift((points, np.c_[b, a]), (points, np.c_[a, b]), "irace", points)
    assert words.endswith("at 500 -10.0 [-13.0, -7.0] (below), at 1000 +10.0 [+7.0, +13.0] (above)")


def test_a_challenger_is_paired_seed_by_seed_with_the_default():
    import benchmarks.search_efficiency as se

    points = [1, 2]
    default = np.array([[1.0, 5.0], [1.0, 6.0], [1.0, 7.0]])  # seeds 0, 1, 2
    challenger = np.array([[1.0, 9.0], [1.0, 4.0], [1.0, 8.0]])  # seeds 2, 0, 1: -1, +2, +2 on seeds 0, 1, 2
    figure = {"tiny": {se.DEFAULT_ARM: (points, default), "turns-dawis": (points, challenger)}}
    seeds_of = {"tiny": {se.DEFAULT_ARM: [0, 1, 2], "turns-dawis": [2, 0, 1]}}
    line = next(x for x in se.targets(figure, seeds_of) if x.startswith("- tiny: turns-dawis less"))
    assert "median over common seeds +2.000 [-1.000, +2.000]" in line
    assert "turns-dawis against cued-turns, paired over 3 seeds: below on 1 at the end" in line
    assert "cued-turns against turns-dawis, paired over 3 seeds: below on 2 at the end" in line
