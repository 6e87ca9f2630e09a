"""The thesis's experiment protocols, at a tiny scale, on the real simulator and estimators."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from optimizer.experiments import make_targets, prediction_experiment, score_predictions
from sim.errors import PfsmError
from sim.fsm import emit_fsm, parse_fsm

DATA = Path(__file__).parent / "data"
FSM_947 = parse_fsm((DATA / "chocolate_foraging_elites.txt").read_text().splitlines()[1])


def _traces():
    from sim import derive_seeds, run_many

    return run_many(FSM_947, "foraging", derive_seeds(0, 2), steps=80, robots=6)


@pytest.mark.parametrize("kind", ["params-mild", "params-drastic", "random", "neighbourhood"])
def test_targets_are_distinct_and_of_their_kind(kind):
    targets = make_targets(FSM_947, _traces(), kind, 8, np.random.default_rng(0))
    texts = [emit_fsm(t.fsm, with_id=False) for t in targets]
    assert len(texts) == 8 and len(set(texts)) == 8 and emit_fsm(FSM_947, with_id=False) not in texts
    if kind.startswith("params"):
        for t in targets:  # only transition parameters change
            assert [s.behaviour for s in t.fsm.states] == [s.behaviour for s in FSM_947.states]
            assert [[(tr.target, tr.condition) for tr in s.transitions] for s in t.fsm.states] == \
                   [[(tr.target, tr.condition) for tr in s.transitions] for s in FSM_947.states]
            assert t.state_map == (0, 1, 2)


def test_removal_targets_are_every_single_state_removal():
    targets = make_targets(FSM_947, _traces(), "removal", 0, np.random.default_rng(0))
    assert [t.state_map.count(None) for t in targets] == [1, 1, 1]
    assert [t.state_map.index(None) for t in targets] == [0, 1, 2]
    with pytest.raises(PfsmError, match="unknown target kind"):
        make_targets(FSM_947, _traces(), "nope", 3, np.random.default_rng(0))


def test_prediction_protocol_end_to_end():
    result = prediction_experiment(FSM_947, "foraging", kind="removal", estimators=["naive", "dwis", "ire"],
                                   runs=2, steps=80, robots=6, seed=1)
    assert len(result.targets) == len(result.measured) == 3
    naive = result.scores[0]
    assert naive.predictions == [result.base_mean] * 3  # naive predicts "nothing changes"
    assert [s.estimator for s in result.scores] == ["naive", "dwis", "ire"]
    for s in result.scores:
        assert len(s.predictions) == 3 and np.isfinite(s.nse) and s.seconds_per_target >= 0


def test_score_predictions_by_hand():
    measured, predicted = [4.0, 2.0, 0.0, 6.0], [3.0, 2.0, 1.0, 5.0]
    s = score_predictions(measured, 5.0, "x", predicted, 0.01)
    assert s.nse == pytest.approx(np.mean([1 / 4, 0, 1, 1 / 6]))  # (J-P)^2/J, and P^2 where J = 0
    assert s.spearman == pytest.approx(1.0)
    assert s.top3_hit
    assert s.p_k[0] == pytest.approx((5 - 6) / 5)  # the top prediction is the best target


def test_cli_experiment_json():
    done = subprocess.run([sys.executable, "-m", "optimizer.cli", "experiment", "prediction", "--mission",
                           "aggregation", "--base", "--nstates 1 --s0 0 --rwm0 20", "--kind", "random", "--targets",
                           "3", "--runs", "2", "--steps", "60", "--robots", "5", "-e", "naive", "-e", "pdis",
                           "--json"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    data = json.loads(done.stdout)
    assert len(data["targets"]) == 3 and [s["estimator"] for s in data["scores"]] == ["naive", "pdis"]
    bad = subprocess.run([sys.executable, "-m", "optimizer.cli", "experiment", "prediction", "--kind", "nope",
                          "--base", "--nstates 1 --s0 1"], capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "--kind 'nope'" in bad.stderr
