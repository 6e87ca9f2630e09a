"""benchmarks/analyses/p_k_replicates.py on the committed foraging local-search results (no simulation)."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import pytest

from benchmarks import thesis_experiments as te
from benchmarks.analyses import p_k_replicates as pkr
from sim.errors import PfsmError

COMMITTED = Path(__file__).resolve().parent.parent / "docs/results/local-search-foraging"


def test_a_duplicated_replicate_pools_to_the_same_shares_and_is_held_out_exactly(tmp_path):
    first, second = tmp_path / "local-search-foraging", tmp_path / "local-search-foraging-seed1"
    for d in (first, second):
        d.mkdir()
        shutil.copy(COMMITTED / "results.csv", d / "results.csv")
    rows = te.read_csv(COMMITTED / "results.csv")
    shares = {e: te.way_to_perfect(te.p_k_table(rows), e) for e in te.ESTIMATORS}
    best = max((e for e in shares if shares[e] == shares[e]), key=shares.get)

    text = pkr.report("foraging", [first, second])

    # the same 10 neighbourhoods twice: every pooled mean share is the replicate's, and the estimator
    # picked on replicate 0 scores on replicate 1 exactly what it scored there
    for e in ("dwis", "pdis", "naive"):
        line = next(ln for ln in text.splitlines() if ln.startswith(f"{e} "))
        assert line.count(f"{round(100 * shares[e]):>5} %") == 3
    assert f"Held out: {best}, the best on replicate 0 ({100 * shares[best]:.0f} %)" in text
    assert f"neighbourhoods: {100 * shares[best]:.0f} % [" in text
    assert "Pooled over 20 neighbourhoods" in text
    # the paired difference is the difference of the two shares, and nothing between a ranking and itself
    gap = pkr.paired_difference(pkr.p3(rows), "dwis", "dawis")[0]
    assert gap == pytest.approx(shares["dwis"] - shares["dawis"])
    assert pkr.paired_difference(pkr.p3(rows), "dwis", "dwis") == (0.0, (0.0, 0.0))


def test_a_missing_replicate_is_a_precise_error(tmp_path):
    with pytest.raises(PfsmError, match="results.csv does not exist"):
        pkr.report("foraging", [COMMITTED, tmp_path / "local-search-foraging-seed1"])


def test_replicates_are_found_in_seed_order(tmp_path, monkeypatch):
    monkeypatch.setattr(pkr, "ROOT", tmp_path)
    for name in ("local-search-shelter", "local-search-shelter-seed10", "local-search-shelter-seed2"):
        (tmp_path / "docs/results" / name).mkdir(parents=True)
    assert [d.name for d in pkr.replicate_dirs("shelter")] == [
        "local-search-shelter", "local-search-shelter-seed2", "local-search-shelter-seed10"]


def test_a_preregistered_ranking_is_tested_only_on_the_replicates_it_had_not_seen(tmp_path):
    dirs = [tmp_path / name for name in ("local-search-foraging", "local-search-foraging-seed1",
                                         "local-search-foraging-seed2")]
    for d in dirs:
        d.mkdir()
        shutil.copy(COMMITTED / "results.csv", d / "results.csv")
    rows = te.read_csv(COMMITTED / "results.csv")
    table = te.p_k_table(rows)
    assert "no replicate from 2 on yet" in pkr.report("foraging", dirs[:2])
    text = pkr.report("foraging", dirs)
    # replicate 2 alone is the committed report again, and its operator gains come from its own other bases
    for name in pkr.PREREGISTERED:
        line = next(ln for ln in text.splitlines() if ln.startswith(f"- Preregistered {name}, held out"))
        assert f"10 neighbourhoods, cross-fitted over their bases only): {100 * te.way_to_perfect(table, name):.0f} %" \
            in line
        assert f"dwis there {100 * te.way_to_perfect(table, 'dwis'):.0f} %" in line


def test_false_gains_count_clearly_harmful_visible_targets_predicted_as_gains():
    def row(measured, se, pred):
        return {"base": "a", "base_mean": 10.0, "measured_mean": measured, "measured_se": se,
                **{f"{e}_pred": pred for e in te.ESTIMATORS}}

    rows = [row(5.0, 1.0, 11.0),   # harmful (5 < 10 - 3), predicted a gain
            row(5.0, 1.0, 9.0),    # harmful, predicted a loss
            row(8.0, 1.0, 11.0),   # not clearly harmful (8 > 7)
            row(2.0, 1.0, 10.0),   # harmful but invisible (prediction = base mean): not counted
            row(12.0, 1.0, 11.0)]  # a gain
    assert pkr.false_gains(rows, "dwis") == (0.5, 2)
    assert math.isnan(pkr.false_gains(rows[2:3], "dwis")[0])


def test_uninformed_rankings_put_what_is_sees_first_in_the_named_order():
    def row(measured, pred, ess):
        return {"base": "a", "base_mean": 10.0, "measured_mean": measured, "measured_se": 1.0,
                **{f"{e}_pred": pred for e in te.ESTIMATORS}, "dwis_ess": ess}

    # visible: measured 9 (ESS 50, closest), 14 (ESS 10), 3 (ESS 5, predicted highest); invisible: measured 20
    rows = pkr.with_uninformed([row(9.0, 10.5, 50.0), row(14.0, 9.0, 10.0), row(3.0, 12.0, 5.0),
                                row(20.0, 10.0, 80.0)])
    closest = [r["closest-first_pred"] for r in rows]
    assert closest[3] == 10.0 and closest[0] > closest[1] > closest[2] > 10.0  # the invisible one last
    by_dwis = [r["dwis-visible-first_pred"] for r in rows]
    assert by_dwis[2] > by_dwis[0] > by_dwis[1] > by_dwis[3]
    assert len({r["visible-first_pred"] for r in rows[:3]}) == 1  # tied: p_k breaks them at random
    per = te.p_k_by_neighbourhood(rows, (1, 3), extra=tuple(pkr.UNINFORMED))[0]
    assert per["closest-first"] == pytest.approx([(10 - 9) / 10, (10 - 14) / 10])
    assert per["dwis-visible-first"] == pytest.approx([(10 - 3) / 10, (10 - 14) / 10])
    assert per["visible-first"][0] == pytest.approx((10 - (9 + 14 + 3) / 3) / 10)
