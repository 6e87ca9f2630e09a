"""The Optuna arm of the search benchmark (benchmarks/optuna_tpe): its space is pfsm's grammar, its runs resume."""

from __future__ import annotations

import json

import optuna
import pytest

import benchmarks.optuna_tpe.run_tpe as tpe
from benchmarks.irace.params import chocolate_params
from sim.fsm import IRACE_MAX_STATES, parse_fsm

optuna.logging.set_verbosity(optuna.logging.WARNING)


def _sampled(sampler: optuna.samplers.BaseSampler, n: int) -> tuple[list[str], set[str]]:
    fsms, names = [], set()
    study = optuna.create_study(direction="maximize", sampler=sampler)

    def objective(trial: optuna.Trial) -> float:
        fsms.append(tpe.suggest_fsm(trial))
        names.update(name.split("|")[0] for name in trial.params)
        return float(len(fsms[-1]) % 7)  # any score: TPE then samples off its startup trials too

    study.optimize(objective, n_trials=n)
    return fsms, names


def test_every_sample_of_the_space_is_a_valid_fsm_and_every_grammar_parameter_is_reachable():
    fsms, names = _sampled(optuna.samplers.RandomSampler(seed=3), 400)
    for text in fsms:
        fsm = parse_fsm(text, strict=True)  # the irace domain: <= 4 states, every value in range
        assert 1 <= fsm.n_states <= IRACE_MAX_STATES
    assert names == {p.name for p in chocolate_params()}  # the space is the grammar's, generated from sim.fsm
    assert len({parse_fsm(t).n_states for t in fsms}) == IRACE_MAX_STATES


def test_tpe_s_own_samples_stay_in_the_grammar():
    with pytest.warns(optuna.exceptions.ExperimentalWarning):  # `group`, Optuna's setting for conditional spaces
        sampler = optuna.samplers.TPESampler(seed=1, multivariate=True, group=True, n_startup_trials=5)
    fsms, _ = _sampled(sampler, 40)
    assert all(parse_fsm(t, strict=True) for t in fsms)


def test_a_run_killed_midway_resumes_to_the_same_result(tmp_path, monkeypatch):
    whole = tpe.run_tpe("aac", 40, 2, tmp_path / "whole", steps=30, robots=4)
    calls = {"n": 0}
    real = tpe.score_job

    def dies_after_17(job):
        calls["n"] += 1
        if calls["n"] > 17:
            raise KeyboardInterrupt
        return real(job)

    monkeypatch.setattr(tpe, "score_job", dies_after_17)
    with pytest.raises(KeyboardInterrupt):
        tpe.run_tpe("aac", 40, 2, tmp_path / "cut", steps=30, robots=4)
    assert not (tmp_path / "cut" / "result.json").exists()
    monkeypatch.setattr(tpe, "score_job", real)
    again = tpe.run_tpe("aac", 40, 2, tmp_path / "cut", steps=30, robots=4)
    cached = len((tmp_path / "cut" / "cache.jsonl").read_text().splitlines())
    assert {**again, "wall_s": 0} == {**whole, "wall_s": 0} and cached <= whole["runs_used"]  # repeats: cached
    assert whole["runs_used"] == 40 and tpe.trajectory(tmp_path / "cut")[-1][1] == whole["best"]
    assert json.loads((tmp_path / "cut" / "run.json").read_text())["seeds_per_trial"] == tpe.SEEDS_PER_TRIAL


def test_a_directory_of_another_run_is_refused(tmp_path):
    tpe.run_tpe("aac", 10, 1, tmp_path / "r", steps=20, robots=3)
    (tmp_path / "r" / "result.json").unlink()
    with pytest.raises(SystemExit, match="another run"):
        tpe.run_tpe("aac", 10, 2, tmp_path / "r", steps=20, robots=3)
