"""benchmarks/analyses/dwis_variants.py: its p_3 table agrees with the local-search reports' (no simulation)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from benchmarks import thesis_experiments as te
from benchmarks.analyses import dwis_variants as dv

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("mission", ["shelter", "foraging"])
def test_a_variant_column_ranks_as_the_estimator_it_copies(mission):
    rows = te.read_csv(ROOT / "docs/results" / f"local-search-{mission}" / "results.csv")
    rows = [{**r, **{f"{v}_pred": r["dwis_pred"] for v in dv.VARIANTS}} for r in rows]
    mine = dv.p3_table(rows)
    theirs = te.p_k_by_neighbourhood(rows, (3,))
    assert len(mine) == len(theirs) == 10
    for a, b in zip(mine, theirs, strict=True):
        for name in ("random", "perfect", "dwis", "pdis"):
            assert a[name][0] == pytest.approx(b[name][0]) or (math.isnan(a[name][0]) and math.isnan(b[name][0]))
        for v in dv.VARIANTS:
            assert a[v][0] == pytest.approx(b["dwis"][0])


def test_every_variant_is_a_dwis_option_set():
    from estimators import list_estimators
    options = {e["name"]: {**e["options"], **e["common_options"]} for e in list_estimators()}["dwis"]
    for opts in dv.VARIANTS.values():
        assert set(opts) <= set(options)


def test_an_operator_variant_over_a_copied_column_ranks_as_dwis_op():
    """dwis-w100+op over a dwis-w100 column that copies dwis is dwis+op, neighbourhood by neighbourhood."""
    rows = te.read_csv(ROOT / "docs/results" / "local-search-foraging" / "results.csv")
    rows = [{**r, **{f"{v}_pred": r["dwis_pred"] for v in dv.VARIANTS}} for r in rows]
    for a in dv.p3_table(rows):
        for n in dv.OPERATOR_VARIANTS:
            assert a[n][0] == pytest.approx(a["dwis+op"][0])
    assert set(dv.OPERATOR_VARIANTS.values()) <= set(dv.VARIANTS)
    assert set(dv.HELD_OUT_FROM) == {*dv.VARIANTS, *dv.OPERATOR_VARIANTS}
