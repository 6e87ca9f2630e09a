"""The design loop: exact budget, monotone acceptance, determinism (serial = parallel = Dask), resume."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from optimizer.config import TEST_MASTER, SearchConfig, fresh_seeds
from optimizer.event_log import EventLog, read_config
from optimizer.loop import _Entry, _Search, search
from optimizer.racing import paired_worse_p, race_stages
from optimizer.run_store import RunStore
from sim import SimJob, derive_seeds, run_job
from sim.errors import PfsmError
from sim.fsm import parse_fsm

# State 2 is never entered (its only way in is a white-floor transition from state 1, which nobody enters):
# changes confined to state 2 (or 1) are no-ops on every seed.
NOOP_RICH = ("--nstates 3 --s0 0 --rwm0 20 --n0 1 --n0x0 1 --c0x0 5 --p0x0 0 --s1 1 --n1 1 --n1x0 1 --c1x0 2 "
             "--p1x0 0.5 --s2 2 --n2 1 --n2x0 0 --c2x0 5 --p2x0 0.5")

# Tiny but real: the simulator runs 6 robots for 60 steps, 4 seeds per FSM, races of 2 then 4 seeds.
SMALL = dict(mission="aggregation", budget=40, top_k=2, neighbours=6, runs=4, steps=60, robots=6, seed=5,
             estimator="dwis", population=4, test_runs=3, patience=0)
PFSM = [sys.executable, "-m", "optimizer.cli"]


def events(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]


def score_lines(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "scores.jsonl").read_text().splitlines()]


def _wait_for_measurements(out: Path, count: int, proc: subprocess.Popen, timeout: float = 300) -> None:
    """Block until the search in `out` has logged `count` measurements (a loaded CI machine may be slow)."""
    log = out / "events.jsonl"
    deadline = time.time() + timeout
    while not (log.exists() and log.read_text().count('"measure"') >= count):
        if proc.poll() is not None or time.time() > deadline:
            proc.kill()
            pytest.fail(f"the search did not log {count} measurements (exit code {proc.poll()})")
        time.sleep(0.05)


def test_budget_is_exact_with_racing_and_acceptance_needs_every_seed(tmp_path):
    config = SearchConfig(**SMALL)
    result = search(config, tmp_path)
    log = events(tmp_path)
    epochs = {0: log[0]["seeds"], **{e["epoch"]: e["seeds"] for e in log if e["event"] == "baseline"}}
    assert len(epochs) > 1  # the population winner and every improvement were measured again on fresh seeds
    search_seeds = {seed for seeds in epochs.values() for seed in seeds}
    measured = {(e["fsm"], seed) for e in log if e["event"] == "measure" for seed in epochs[e["epoch"]][: e["runs"]]}
    lines = [r for r in score_lines(tmp_path) if r["seed"] in search_seeds]
    simulated = [r for r in lines if not r.get("replayed")]
    replayed = len(lines) - len(simulated)  # read off the current's traces (sim.replay): free
    assert replayed == sum(e["replayed"] for e in log if e["event"] == "measure")
    # every run charged is a run simulated once, and the budget counts exactly those
    assert result.budget_used == len(measured) - replayed == len(simulated) == len({(r["key"], r["seed"])
                                                                                   for r in simulated})
    assert config.budget - config.runs < result.budget_used <= config.budget
    assert any(e["event"] == "drop" for e in log)  # racing dropped someone: the budget bought more candidates
    assert all(e["runs"] < config.runs for e in log if e["event"] == "drop")
    full = {(e["iteration"], e["fsm"]): e for e in log if e["event"] == "measure" and e["runs"] == config.runs}
    current = None
    for e in log:
        if e["event"] == "baseline":
            current = e["mean"]
        if e["event"] == "decision":
            assert e["current_mean"] == current
            if e["accepted"]:  # never on fewer than --runs seeds, and never worse
                assert (e["iteration"], e["fsm"]) in full
                assert e["mean"] > current if e["improved"] else e["mean"] == current
                current = e["mean"]  # until a baseline event measures it again
    assert log[-1]["event"] == "end" and log[-1]["best_fsm"] == result.best_fsm
    # only the current FSM keeps its traces on disk (of the seeds of its last epochs)
    kept = {p.parent for p in (tmp_path / "runs").rglob("*.npz")}
    assert len(kept) == 1


def test_racing_drops_a_candidate_worse_on_every_seed_early(tmp_path):
    """A scripted race: the bad candidate goes after the first stage, the good one runs to the end."""
    config = SearchConfig(**{**SMALL, "runs": 10})
    state = _Search(config, tmp_path, EventLog(tmp_path / "events.jsonl"), None, None)
    state.seeds = list(range(10))
    truth = {"good": np.arange(10.0) + 1.0, "bad": np.arange(10.0) - 3.0 + 0.1 * (np.arange(10) % 2)}

    class Scripted:
        runs: set = set()

        @property
        def budget_used(self):
            return len(self.runs)

        def scores(self, requests, charge=True, replay=None):
            self.runs |= {(text, seed) for text, seeds in requests for seed in seeds}
            return [truth[text][: len(seeds)] for text, seeds in requests]

    state.m = Scripted()
    entries = [_Entry(None, name, name, "visible") for name in ("bad", "good")]
    survivors = state._race(entries, "candidate", np.arange(10.0))
    assert [e.text for e in survivors] == ["good"]
    assert entries[0].dropped and len(entries[0].scores) == 2  # after the first stage of 2 seeds
    assert state.m.budget_used == 2 + 10
    assert race_stages(10, 2) == [2, 5, 10] and race_stages(30, 2) == [2, 5, 13, 30] and race_stages(10, 0) == [10]
    assert paired_worse_p([1, 2, 3], [1, 2, 3]) == 1.0 and paired_worse_p([0, 0], [1, 1]) == 0.0
    assert paired_worse_p([5, 9], [1, 2]) > 0.5


def test_no_op_and_duplicate_candidates_are_never_simulated(tmp_path):
    config = SearchConfig(**{**SMALL, "budget": 60, "neighbours": 12, "initial": NOOP_RICH})
    search(config, tmp_path)
    log = events(tmp_path)
    skipped = {(e["iteration"], c["fsm"]) for e in log if e["event"] == "neighbourhood" for c in e["candidates"]
               if c["evidence"] in ("noop", "duplicate")}
    assert any(it == 1 for it, _ in skipped)  # the start has unvisited states: some mutations only touch them
    raced = [(e["iteration"], e["fsm"]) for e in log if e["event"] == "measure" and e["runs"] == 2]
    assert raced and not skipped & set(raced)  # never simulated in the iteration that found it a no-op
    assert len({fsm for _, fsm in raced}) == len(raced)  # no FSM raced twice


def test_replayed_runs_are_the_simulated_ones_and_twins_are_never_raced(tmp_path):
    config = SearchConfig(**{**SMALL, "budget": 80, "neighbours": 12, "initial": NOOP_RICH})
    result = search(config, tmp_path)
    log = events(tmp_path)
    store = RunStore(tmp_path, config.mission, config.steps, config.robots)
    text_of = {store.key(e["fsm"]): e["fsm"] for e in log if e["event"] == "measure"}
    replayed = [r for r in score_lines(tmp_path) if r.get("replayed")]
    assert replayed and result.replayed_runs == len(replayed)  # the current's traces answered for some runs
    for r in replayed:  # each is the run the simulator gives
        run = run_job(SimJob(text_of[r["key"]], config.mission, r["seed"], config.steps, config.robots))
        assert run.score == r["score"]
        kept = store.trace(text_of[r["key"]], r["seed"])
        if kept is not None:
            assert np.array_equal(kept.state, run.state) and np.array_equal(kept.fired, run.fired)
    store.close()
    twins = {(e["iteration"], c["fsm"]) for e in log if e["event"] == "neighbourhood" for c in e["candidates"]
             if c["evidence"] == "twin"}
    raced = {(e["iteration"], e["fsm"]) for e in log if e["event"] == "measure" and e["role"] == "candidate"}
    assert twins and not twins & raced


def test_with_replay_params_a_parameter_the_robots_cannot_tell_is_a_twin(tmp_path):
    start = ("--nstates 2 --s0 4 --att0 2.3 --n0 1 --n0x0 0 --c0x0 5 --p0x0 0.05 --s1 5 --rep1 3.5 --n1 1 "
             "--n1x0 0 --c1x0 5 --p1x0 0.1")
    base = {**SMALL, "budget": 40, "initial": start, "mix": {"change_behaviour_param": 1.0}}

    def same_module_candidates(out):  # (iteration, FSM, evidence) of the neighbours the simulator runs alike
        found, current = [], start
        for e in events(out):
            if e["event"] == "neighbourhood":
                modules = [s.module for s in parse_fsm(current).states]
                found += [(e["iteration"], c["fsm"], c["evidence"]) for c in e["candidates"]
                          if [s.module for s in parse_fsm(c["fsm"]).states] == modules]
            elif e["event"] == "decision" and e["accepted"]:
                current = e["fsm"]
        return found

    search(SearchConfig(**base), tmp_path / "off")
    assert {ev for _, _, ev in same_module_candidates(tmp_path / "off")} == {"invisible"}  # raced for nothing
    search(SearchConfig(**base, replay_params=True), tmp_path / "on")
    found = same_module_candidates(tmp_path / "on")
    raced = {(e["iteration"], e["fsm"]) for e in events(tmp_path / "on")
             if e["event"] == "measure" and e["role"] == "candidate"}
    assert found and {ev for _, _, ev in found} == {"twin"} and not {(i, f) for i, f, _ in found} & raced


def test_the_neighbourhood_sees_where_the_current_s_robots_were(tmp_path, monkeypatch):
    """The cued mix (the default) draws entries from the current's observations on the search's seeds."""
    import optimizer.loop as search_module
    from optimizer.mutations import observation_counts
    from sim.runner import run_many

    seen = []

    def spy(fsm, rng, size, *, mix, context):
        seen.append((fsm, mix, context))
        return neighbourhood(fsm, rng, size, mix=mix, context=context)

    neighbourhood = search_module.neighbourhood
    monkeypatch.setattr(search_module, "neighbourhood", spy)
    start = NOOP_RICH
    search(SearchConfig(**{**SMALL, "budget": 16, "initial": start}), tmp_path / "s")
    (first, mix, ctx), *_ = seen
    assert SearchConfig().mix == "cued" and mix == "cued"
    seeds = next(e for e in events(tmp_path / "s") if e["event"] == "start")["seeds"]
    traces = run_many(start, SMALL["mission"], seeds, steps=SMALL["steps"], robots=SMALL["robots"])
    np.testing.assert_array_equal(ctx.observations, observation_counts(traces))


def test_finalists_choose_the_best_on_new_seeds_within_the_budget(tmp_path):
    config = SearchConfig(**{**SMALL, "budget": 100, "runs": 3, "finalists": 2, "patience": 2})
    result = search(config, tmp_path)
    log = events(tmp_path)
    final = next(e for e in log if e["event"] == "finalists")
    start = next(e["fsm"] for e in log if e["event"] == "population")
    assert start in final["fsms"] and 2 <= len(final["fsms"]) <= 3 and len(final["seeds"]) == 2 * config.runs
    earlier = {seed for e in log if e["event"] in ("start", "baseline") for seed in e["seeds"]}
    assert not earlier & set(final["seeds"]) and not set(fresh_seeds(config.test_runs)) & set(final["seeds"])
    measured = {e["fsm"]: e["scores"] for e in log if e["event"] == "measure" and e["role"] == "finalist"}
    assert set(measured) == set(final["fsms"]) and all(len(s) == 2 * config.runs for s in measured.values())
    best = max(final["fsms"], key=lambda t: np.mean(measured[t]))  # first of equals, as the search keeps it
    assert final["fsm"] == best and result.best_mean == pytest.approx(np.mean(measured[best]))
    assert parse_fsm(result.best_fsm) == parse_fsm(best)
    loop_end = max(e.get("budget_used", 0) for e in log if e.get("role") != "finalist" and e["event"] != "finalists"
                   and e["event"] not in ("test", "end", "best"))
    assert loop_end <= config.budget - config.final_reserve < result.budget_used <= config.budget
    with pytest.raises(PfsmError, match="finalists"):
        SearchConfig(**{**SMALL, "budget": 40, "runs": 4, "finalists": 4})


# State 0 explores for one checked tick and always leaves: its walk length never acts.
BRIEF_EXPLORATION = ("--nstates 2 --s0 0 --rwm0 20 --n0 1 --n0x0 0 --c0x0 5 --p0x0 1 --s1 2 --n1 1 --n1x0 0 "
                     "--c1x0 5 --p1x0 0.02")


def test_a_candidate_whose_runs_are_the_currents_is_dropped_after_the_first_stage(tmp_path):
    config = SearchConfig(**{**SMALL, "budget": 80, "neighbours": 12, "initial": BRIEF_EXPLORATION,
                             "invisible_slots": 2, "top_k": 3, "drop_copies": True})
    search(config, tmp_path)
    log = events(tmp_path)
    seeds, current, copies = log[0]["seeds"], None, []
    for e in log:
        if e["event"] == "baseline":
            seeds = e["seeds"]
        if e["event"] == "measure" and e["role"] == "initial":
            current = e["fsm"]
        if (e["event"] == "decision" and e["accepted"]) or e["event"] == "restart":
            current = e["fsm"]
        if e["event"] == "drop" and "bit for bit" in e["reason"]:
            copies.append((e["fsm"], current, seeds[: e["runs"]], e["runs"]))
    assert copies
    for fsm, cur, on, runs in copies:
        assert runs < config.runs  # dropped before the end of its race
        for seed in on:  # the simulator says the same: every trace array equal
            mine, theirs = (run_job(SimJob(f, config.mission, seed, config.steps, config.robots)) for f in (fsm, cur))
            assert mine.score == theirs.score and np.array_equal(mine.objective, theirs.objective)
            assert np.array_equal(mine.neighbours, theirs.neighbours) and np.array_equal(mine.ground, theirs.ground)


def test_test_seeds_never_overlap_search_seeds(tmp_path):
    test = set(fresh_seeds(30))
    assert len(test) == 30
    for seed in range(200):
        assert not test & set(derive_seeds(seed, 30))
    with pytest.raises(PfsmError, match="reserved"):
        SearchConfig(seed=TEST_MASTER)
    result = search(SearchConfig(**SMALL), tmp_path)
    log = events(tmp_path)
    tested = [r for r in score_lines(tmp_path) if r["seed"] in test]
    assert len(tested) == result.test_runs_used == 2 * SMALL["test_runs"] or result.best_fsm == result.start_fsm
    search_seeds = {s for e in log if e["event"] in ("start", "baseline") for s in e["seeds"]}
    assert not {r["seed"] for r in tested} & search_seeds
    tests = {e["which"]: e["mean"] for e in log if e["event"] == "test"}
    assert tests == {"start": result.start_test_mean, "best": result.best_test_mean}
    assert log[-1]["best_test_mean"] == result.best_test_mean


def test_a_random_start_in_foraging_leaves_the_zero_plateau(tmp_path):
    """From the stop FSM (every score 0), sideways moves and restarts find a foraging design."""
    config = SearchConfig(mission="foraging", budget=150, runs=3, steps=400, robots=20, neighbours=10, seed=2,
                          initial="--nstates 1 --s0 1", patience=4, test_runs=0)
    result = search(config, tmp_path)
    assert result.start_mean == 0.0 < result.best_mean


def test_time_limit_pauses_and_resume_finishes_the_same_search(tmp_path):
    config = SearchConfig(**SMALL)
    whole = search(config, tmp_path / "whole")
    paused = search(config, tmp_path / "paused", time_limit=1e-9)
    assert paused.reason == "time limit" and events(tmp_path / "paused")[-1]["event"] == "paused"
    resumed = search(config, tmp_path / "paused")
    assert resumed == whole
    assert events(tmp_path / "paused") == events(tmp_path / "whole")


def test_same_seed_same_search_serial_equals_parallel(tmp_path):
    config = SearchConfig(**SMALL)
    serial = search(config, tmp_path / "serial")
    with ProcessPoolExecutor(2) as pool:
        parallel = search(config, tmp_path / "parallel", executor=pool)
    assert serial == parallel
    assert events(tmp_path / "serial") == events(tmp_path / "parallel")


def test_dask_cluster_gives_the_same_search(tmp_path):
    distributed = pytest.importorskip("distributed")
    config = SearchConfig(**{**SMALL, "budget": 20})
    serial = search(config, tmp_path / "serial")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cl, \
            distributed.Client(cl) as client:
        on_dask = search(config, tmp_path / "dask", executor=client.get_executor())
    assert serial == on_dask


@pytest.mark.parametrize("ranker", ["random", "all", "oracle"])
def test_baseline_rankers(tmp_path, ranker):
    config = SearchConfig(**{**SMALL, "estimator": ranker, "budget": 24, "neighbours": 3})
    result = search(config, tmp_path)
    log = events(tmp_path)
    hood = next(e for e in log if e["event"] == "neighbourhood")
    if ranker == "all":  # every open candidate of the neighbourhood is raced
        assert len(hood["chosen"]) == sum(c["evidence"] not in ("noop", "duplicate", "twin")
                                          for c in hood["candidates"])
    if ranker == "oracle":  # everything measured off budget, ranked by the truth
        assert all("truth" in hood["candidates"][i] for i in hood["chosen"])
    assert result.budget_used <= config.budget


def _wait_for_a_race(out: Path, proc: subprocess.Popen, timeout: float = 300) -> None:
    """Block until a candidate's race has logged its first stage (and not yet its last)."""
    log = out / "events.jsonl"
    deadline = time.time() + timeout
    while True:
        lines = log.read_text().splitlines() if log.exists() else []
        if lines and '"role": "candidate"' in lines[-1] and '"runs": 2,' in lines[-1]:
            return
        if proc.poll() is not None or time.time() > deadline:
            proc.kill()
            pytest.fail(f"the search logged no race in progress (exit code {proc.poll()})")
        time.sleep(0.01)


def test_resume_after_a_sigkill_mid_race_gives_the_same_result_and_log(tmp_path):
    args = ["search", "--mission", "aggregation", "--budget", "40", "--top-k", "2", "--neighbours", "6", "--runs",
            "4", "--steps", "60", "--robots", "6", "--seed", "11", "--population", "4", "--test-runs", "3",
            "--finalists", "1", "--json"]
    whole = subprocess.run([*PFSM, *args, "--out", str(tmp_path / "whole")], capture_output=True, text=True)
    assert whole.returncode == 0, whole.stderr
    expected = json.loads(whole.stdout)

    out = tmp_path / "crashed"
    proc = subprocess.Popen([*PFSM, *args, "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    _wait_for_a_race(out, proc)  # then kill it hard, mid-race
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert '"end"' not in (out / "events.jsonl").read_text()
    assert len(score_lines(out)) >= 8  # the population's runs at least are on disk

    resumed = subprocess.run([*PFSM, "search", "--resume", str(out), "--json"], capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr
    got = json.loads(resumed.stdout)
    for key in ("best_fsm", "best_mean", "best_test_mean", "budget_used", "iterations", "accepted", "reason"):
        assert got[key] == expected[key]
    argos = f"automode_main -n -c {got['mission']}.argos --seed 1 --fsm-config --nstates"
    assert got["argos_command"].startswith(argos)
    assert parse_fsm(got["argos_command"]).states == parse_fsm(got["best_fsm"]).states
    assert events(out) == events(tmp_path / "whole")  # the log reads as if nothing happened
    assert any(e["event"] == "finalists" for e in events(out))


def _default_sigint() -> None:
    """In the child: Ctrl-C as at a terminal, even when the test runner ignores it (a shell's background job)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_ctrl_c_stops_cleanly_with_a_resume_hint(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen([*PFSM, "search", "--budget", "300", "--runs", "3", "--steps", "60", "--robots", "6",
                             "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_default_sigint)
    _wait_for_measurements(out, 2, proc)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err[-2000:]
    assert f"pfsm search --resume {out}" in err
    assert "Traceback" not in err
    assert read_config(out).budget == 300


def test_bad_configurations():
    with pytest.raises(PfsmError, match="--budget 5 is smaller than --runs 10"):
        SearchConfig(budget=5)
    with pytest.raises(PfsmError, match="--top-k must be at least 1"):
        SearchConfig(top_k=0)
    with pytest.raises(PfsmError, match="unknown operator mix"):
        SearchConfig(mix="nope")
    with pytest.raises(PfsmError, match="--race-alpha"):
        SearchConfig(race_alpha=1.5)
    with pytest.raises(PfsmError, match="--invisible-ranker 'nope'"):
        SearchConfig(invisible_ranker="nope")
    with pytest.raises(PfsmError, match="--rank-by"):
        SearchConfig(rank_by="best")
    with pytest.raises(PfsmError, match="unknown search option"):
        SearchConfig.from_dict({"budgett": 3})
    with pytest.raises(PfsmError, match="--estimator 'dwiss': known are"):
        SearchConfig(estimator="dwiss")
    with pytest.raises(PfsmError, match="estimator 'dwis' has no option 'windows'"):
        SearchConfig(estimator="dwis", estimator_options={"windows": 3})
    with pytest.raises(PfsmError, match="impossible='skip': expected 'drop' or 'lower'"):
        SearchConfig(estimator="dwis", estimator_options={"impossible": "skip"})
    with pytest.raises(PfsmError, match="window=0: expected None or an integer >= 1"):
        SearchConfig(estimator="pdis", estimator_options={"window": 0})
    with pytest.raises(PfsmError, match="ranker 'random' takes no estimator options"):
        SearchConfig(estimator="random", estimator_options={"gamma": 0.5})


def test_another_configuration_in_the_same_directory_is_refused(tmp_path):
    search(SearchConfig(**{**SMALL, "budget": 4, "test_runs": 0}), tmp_path)
    with pytest.raises(PfsmError, match="holds a search with another configuration"):
        search(SearchConfig(**{**SMALL, "budget": 8}), tmp_path)


def test_cli_summary_and_toml_config(tmp_path):
    toml = tmp_path / "search.toml"
    toml.write_text('mission = "aggregation"\nbudget = 6\nruns = 3\nsteps = 60\nrobots = 6\nneighbours = 4\n'
                    'population = 2\ntest_runs = 2\n')
    env = {**os.environ, "COLUMNS": "200"}
    done = subprocess.run([*PFSM, "search", "--config", str(toml), "--seed", "3", "--out", str(tmp_path / "o"),
                           "--json"], capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert 3 < summary["budget_used"] <= 6 and summary["mission"] == "aggregation"
    config = read_config(tmp_path / "o")
    assert (config.budget, config.seed, config.runs) == (6, 3, 3)
    bad = subprocess.run([*PFSM, "search", "--config", str(tmp_path / "missing.toml")], capture_output=True,
                         text=True)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1


def test_the_estimator_keeps_a_slot_even_when_the_invisible_share_asks_for_all(tmp_path):
    config = SearchConfig(**{**SMALL, "budget": 40, "top_k": 2, "invisible_slots": 5, "neighbours": 10})
    search(config, tmp_path)
    hoods = [e for e in events(tmp_path) if e["event"] == "neighbourhood"]
    assert hoods
    for e in hoods:
        if any(c["evidence"] == "visible" for c in e["candidates"]):
            assert "visible" in e["slots"]


@pytest.mark.parametrize(("rank_by", "key"), [("estimate", "delta"), ("ei", "expected_gain"),
                                              ("p-improve", "p_improve")])
def test_slots_rank_visible_candidates_by_rank_by_and_keep_a_share_for_the_invisible(tmp_path, rank_by, key):
    config = SearchConfig(**{**SMALL, "budget": 60, "top_k": 3, "invisible_slots": 1, "neighbours": 10,
                             "rank_by": rank_by})
    search(config, tmp_path)
    log = events(tmp_path)
    hoods, used = [], 0
    for e in log:  # each neighbourhood with the slots the budget left (candidates that could run to the end)
        if e["event"] == "neighbourhood":
            hoods.append((e, min(config.top_k, (config.budget - used) // config.runs)))
        used = e.get("budget_used", used)
    assert hoods
    for e, k in hoods:
        cands, chosen, slots = e["candidates"], e["chosen"], e["slots"]
        visible = [i for i, c in enumerate(cands) if c["evidence"] == "visible"]
        blind = [i for i, c in enumerate(cands) if c["evidence"] in ("invisible", "flat")]
        n_vis, n_blind = slots.count("visible"), slots.count("invisible")
        assert n_vis + n_blind == len(chosen) <= k
        # the invisible pool gets its share unless it is empty (or the estimator would lose its last slot);
        # more only when the visible pool ran out
        share = min(1, len(blind), k - 1 if visible else k)
        assert n_blind == share or (n_vis == len(visible) and n_blind <= len(blind))
        raced = [i for i, slot in zip(chosen, slots, strict=True) if slot == "visible"]
        by_key = sorted(visible, key=lambda i: (-cands[i][key], -cands[i]["delta"], i))
        assert raced == by_key[:n_vis]
        assert all(cands[i]["evidence"] in ("invisible", "flat") for i, s in zip(chosen, slots, strict=True)
                   if s == "invisible")
    raced_slots = {e["slot"] for e in log if e["event"] == "measure" and e["role"] == "candidate"}
    assert raced_slots <= {"visible", "invisible"} and raced_slots


def test_a_log_written_before_an_option_existed_resumes_as_it_ran(tmp_path):
    from optimizer.event_log import ADDED_FIELDS

    search(SearchConfig(**{**SMALL, "budget": 8, "test_runs": 0}), tmp_path)
    path = tmp_path / "events.jsonl"
    lines = path.read_text().splitlines()
    start = json.loads(lines[0])
    for name in ADDED_FIELDS:
        del start["config"][name]  # as a log of before the option was added has it
    path.write_text("\n".join([json.dumps(start), *lines[1:]]) + "\n")
    config = read_config(tmp_path)
    assert all(getattr(config, name) == value for name, value in ADDED_FIELDS.items())
    assert config == SearchConfig(**{**SMALL, "budget": 8, "test_runs": 0, **ADDED_FIELDS})


def test_an_open_share_draws_at_random_over_every_open_candidate_the_ranked_slots_left(tmp_path):
    config = SearchConfig(**{**SMALL, "budget": 80, "top_k": 4, "invisible_slots": 2, "neighbours": 12,
                             "share_pool": "open", "rank_by": "p-improve"})
    search(config, tmp_path)
    log = events(tmp_path)
    hoods, used = [], 0
    for e in log:
        if e["event"] == "neighbourhood":
            hoods.append((e, min(config.top_k, (config.budget - used) // config.runs)))
        used = e.get("budget_used", used)
    assert hoods
    drawn_visible = 0
    for e, k in hoods:
        cands, chosen, slots = e["candidates"], e["chosen"], e["slots"]
        open_ = [i for i, c in enumerate(cands) if c["evidence"] in ("visible", "invisible", "flat")]
        visible = [i for i, c in enumerate(cands) if c["evidence"] == "visible"]
        ranked = [i for i, s in zip(chosen, slots, strict=True) if s == "visible"]
        drawn = [i for i, s in zip(chosen, slots, strict=True) if s == "open"]
        assert slots == ["visible"] * len(ranked) + ["open"] * len(drawn)  # nothing else, ranked first
        assert ranked == sorted(visible, key=lambda i: (-cands[i]["p_improve"], -cands[i]["delta"], i))[:max(k - 2, 1)]
        assert len(set(chosen)) == len(chosen) == min(k, len(open_)) and set(drawn) <= set(open_)
        drawn_visible += sum(cands[i]["evidence"] == "visible" for i in drawn)
    assert drawn_visible  # the share is not the invisible pool: visible candidates are drawn into it too
    with pytest.raises(PfsmError, match="--share-pool must be one of"):
        SearchConfig(share_pool="visible")
    with pytest.raises(PfsmError, match="takes no --invisible-ranker"):
        SearchConfig(share_pool="open", invisible_ranker="model")


def test_the_ranker_track_record_is_the_spearman_of_its_candidates_first_stage_gains(tmp_path):
    from benchmarks.analyses.ranker_in_search import read_search
    from estimators import spearman

    config = SearchConfig(**{**SMALL, "budget": 120, "steps": 150, "top_k": 3, "invisible_slots": 1,
                             "neighbours": 10})
    result = search(config, tmp_path)
    raced, _, _ = read_search(tmp_path / "events.jsonl")  # the benchmark's own reading of the log
    assert result.ranker_candidates == len(raced) >= 3
    rho = spearman([r["gain"] for r in raced], [r["delta"] for r in raced])
    assert result.ranker_spearman == pytest.approx(rho) and not np.isnan(rho)
    assert events(tmp_path)[-1]["ranker_spearman"] == result.ranker_spearman
    assert search(SearchConfig(**{**SMALL, "estimator": "random"}), tmp_path / "r").ranker_candidates == 0


@pytest.mark.parametrize(("rank_by", "best_first"), [("estimate", True), ("ei", False)])
def test_rank_by_picks_its_own_key(tmp_path, monkeypatch, rank_by, best_first):
    """Predictions where the point delta and the expected gain disagree: each --rank-by follows its own."""
    import estimators
    from estimators import Improvement

    def crafted(name, behaviour, targets, traces, **options):  # delta falls, expected gain rises, with the index
        return [Improvement(value=0.0, delta=-float(i), p_improve=0.5, expected_gain=float(i), lower=-float(i),
                            upper=float(i), ess=1.0, flat=False) for i in range(len(targets))]

    monkeypatch.setattr(estimators, "improvement", crafted)
    config = SearchConfig(**{**SMALL, "budget": 40, "top_k": 3, "invisible_slots": 1, "neighbours": 20,
                             "rank_by": rank_by})
    search(config, tmp_path)
    hoods = [e for e in events(tmp_path) if e["event"] == "neighbourhood" and
             sum(c["evidence"] == "visible" for c in e["candidates"]) > 2]
    assert hoods
    for e in hoods:
        visible = [i for i, c in enumerate(e["candidates"]) if c["evidence"] == "visible"]
        raced = [i for i, slot in zip(e["chosen"], e["slots"], strict=True) if slot == "visible"]
        assert raced == (visible[:len(raced)] if best_first else visible[::-1][:len(raced)])


def test_a_strict_acceptance_counts_only_significant_race_winners(tmp_path):
    for bad in (0.0, 1.5):
        with pytest.raises(PfsmError, match="--accept-alpha"):
            SearchConfig(**{**SMALL, "accept_alpha": bad})
    lenient = search(SearchConfig(**{**SMALL, "budget": 80}), tmp_path / "lenient")
    strict = search(SearchConfig(**{**SMALL, "budget": 80, "accept_alpha": 1e-12}),
                    tmp_path / "strict")
    decisions = [e for e in events(tmp_path / "strict") if e["event"] == "decision"]
    refused = [e for e in decisions if e["mean"] is not None and e["mean"] > e["current_mean"] and not e["improved"]]
    assert all("not significant at 1e-12" in e["reason"] for e in refused)
    assert strict.accepted <= lenient.accepted
    assert lenient.accepted > 0 and refused  # the test bites: some higher means were refused


def _patience_replay(log: list[dict], patience: int, rule: str) -> tuple[int, int]:
    """Replay `--patience` from a search log: (restarts the rule calls for, restarts the log holds).

    "fresh": an improvement is progress only if the new current's fresh-seed mean (its `baseline`)
    beats every earlier current of the climb; "accepted": every accepted improvement is progress.
    """
    climb, stale, pending, restarted, called, held = None, 0, None, False, 0, 0
    for e in log:
        kind = e["event"]
        if kind == "measure" and e["role"] == "initial":
            climb = e["mean"]
        elif kind == "baseline":
            if pending is not None:  # the new current after an improvement, on fresh seeds
                progress = rule == "accepted" or e["mean"] > climb
                climb, stale, pending = max(climb, e["mean"]), 0 if progress else stale + 1, None
            elif climb is None or restarted:  # the start's or a restart point's fresh measurement
                climb, restarted = e["mean"], False
        elif kind == "decision":
            assert pending is None
            if e["improved"]:
                pending = e
            else:
                stale += 1
        elif kind == "restart":
            assert pending is None and stale == patience, (stale, patience)
            held += 1
            climb, stale, restarted = e["mean"], 0, True
        if pending is None and stale == patience and kind in ("decision", "baseline"):
            called += 1
    return called, held


@pytest.mark.parametrize("rule", ["fresh", "accepted"])
def test_patience_counts_only_the_progress_its_rule_names(tmp_path, rule):
    """Restarts come exactly after --patience iterations without progress, as --progress defines it."""
    config = SearchConfig(**{**SMALL, "budget": 200, "patience": 2, "restart_designs": 2, "progress": rule})
    result = search(config, tmp_path)
    called, held = _patience_replay(events(tmp_path), 2, rule)
    assert held >= 1
    assert held == called or (held == called - 1 and result.reason == "budget")


def test_diversify_restarts_from_new_random_designs_every_nth_restart(tmp_path):
    """--diversify 2: restarts 1, 3, 5, ... race --population new random designs; 2, 4, ... perturb the best."""
    config = SearchConfig(**{**SMALL, "budget": 260, "patience": 1, "restart_designs": 2, "diversify": 2})
    search(config, tmp_path)
    log = events(tmp_path)
    restarts = [e for e in log if e["event"] == "restart"]
    assert len(restarts) >= 3
    for n, e in enumerate(restarts):
        assert e["label"].startswith("random design" if n % 2 == 0 else "perturbed best"), (n, e["label"])
    first = restarts[0]["iteration"]  # the designs raced for it: new, random, as many as --population allows
    raced = {e["fsm"] for e in log if e["event"] == "measure" and e["role"] == "restart" and e["iteration"] == first}
    assert len(raced) == restarts[0]["size"] > config.restart_designs
    with pytest.raises(PfsmError, match="--diversify must be >= 0"):
        SearchConfig(diversify=-1)


def test_progress_rule_is_checked():
    with pytest.raises(PfsmError, match="--progress must be one of fresh, accepted"):
        SearchConfig(progress="lucky")


def test_ranked_slots_take_turns_between_keys():
    """`--rank-by p-improve+spread`: the first ranked slot is the best by p_improve, the second the widest interval
    of those left, and so on; one key is a plain ranking, ties broken by the point delta."""
    from optimizer.ranking import ranked_in_turns

    info = [{"delta": 0.0, "p_improve": 0.9, "lower": -1.0, "upper": 1.0},  # best p_improve, spread 2
            {"delta": 1.0, "p_improve": 0.8, "lower": -5.0, "upper": 5.0},  # 2nd p_improve, widest (10)
            {"delta": 2.0, "p_improve": 0.1, "lower": -4.0, "upper": 4.0},  # spread 8
            {"delta": 3.0, "p_improve": 0.1, "lower": -0.5, "upper": 0.5}]  # ties 2 on p_improve: more delta
    assert ranked_in_turns([0, 1, 2, 3], info, ["p-improve"]) == [0, 1, 3, 2]
    assert ranked_in_turns([0, 1, 2, 3], info, ["spread"]) == [1, 2, 0, 3]
    assert ranked_in_turns([0, 1, 2, 3], info, ["p-improve", "spread"]) == [0, 1, 3, 2]
    assert ranked_in_turns([0, 2, 3], info, ["p-improve", "spread"]) == [0, 2, 3]
    assert ranked_in_turns([], info, ["p-improve", "spread"]) == []
    SearchConfig(rank_by="p-improve+spread")
    with pytest.raises(PfsmError, match="joined by '\\+'"):
        SearchConfig(rank_by="p-improve+best")


@given(st.lists(st.sampled_from("abcd"), max_size=12), st.integers(0, 2**32 - 1))
def test_per_operator_order_gives_the_operators_turns(operators, seed):
    """`--invisible-ranker per-operator`: a permutation of the pool in which every turn takes one candidate of each
    operator that still has one, so any prefix holds each operator at most once more than any other still present."""
    from optimizer.ranking import per_operator_order

    pool = list(range(100, 100 + len(operators)))
    order = per_operator_order(pool, operators, np.random.default_rng(seed))
    assert sorted(order) == pool
    op = dict(zip(pool, operators, strict=True))
    left = {o: operators.count(o) for o in set(operators)}
    for n in range(1, len(order) + 1):
        taken = [op[i] for i in order[:n]]
        counts = [taken.count(o) for o in left if taken.count(o) < left[o]]  # operators with candidates left
        assert not counts or max(taken.count(o) for o in left) <= min(counts) + 1


def test_per_operator_share_races_distinct_operators(tmp_path):
    """In a search, the invisible slots of each race go to distinct operators whenever the pool has enough."""
    config = SearchConfig(**{**SMALL, "budget": 120, "top_k": 4, "invisible_slots": 3, "neighbours": 12,
                             "invisible_ranker": "per-operator"})
    search(config, tmp_path)
    checked = 0
    for e in events(tmp_path):
        if e["event"] != "neighbourhood":
            continue
        pool = {c["label"].split(":")[0] for c in e["candidates"] if c["evidence"] in ("invisible", "flat")}
        ops = [e["candidates"][i]["label"].split(":")[0]
               for i, slot in zip(e["chosen"], e["slots"], strict=True) if slot == "invisible"]
        assert len(set(ops)) == min(len(ops), len(pool)), (ops, pool)
        checked += len(ops) > 1
    assert checked
    with pytest.raises(PfsmError, match="--invisible-ranker 'bogus': known are .*random, per-operator"):
        SearchConfig(invisible_ranker="bogus")


@given(st.lists(st.sampled_from("abcd"), max_size=12),
       st.dictionaries(st.sampled_from("abc"), st.lists(st.floats(-1, 1), min_size=1, max_size=3)),
       st.integers(0, 2**32 - 1))
def test_history_order_puts_untried_operators_first_then_the_best_mean_gain(operators, gains, seed):
    """`--invisible-ranker history`: a permutation of the pool, untried operators first, then by mean gain."""
    from optimizer.ranking import history_order

    pool = list(range(100, 100 + len(operators)))
    order = history_order(pool, operators, {o: float(np.mean(g)) for o, g in gains.items()},
                          np.random.default_rng(seed))
    assert sorted(order) == pool
    op = dict(zip(pool, operators, strict=True))
    keys = [-np.inf if op[i] not in gains else -np.mean(gains[op[i]]) for i in order]
    assert keys == sorted(keys)


def test_history_share_races_the_operators_with_the_best_record(tmp_path):
    """In a search, each race's invisible slots go to the candidates whose operator did best on the races before
    (untried first), and an operator has a record exactly when a candidate of it was raced before."""
    config = SearchConfig(**{**SMALL, "budget": 160, "top_k": 4, "invisible_slots": 3, "neighbours": 12,
                             "invisible_ranker": "history"})
    search(config, tmp_path)
    raced: set[str] = set()
    checked = 0
    for e in events(tmp_path):
        if e["event"] != "neighbourhood":
            continue
        cands = e["candidates"]
        pool = [i for i, c in enumerate(cands) if c["evidence"] in ("invisible", "flat")]
        for i in pool:
            assert (cands[i]["operator_gain"] is not None) == (cands[i]["label"].split(":")[0] in raced)

        def key(i: int, cands: list[dict] = cands) -> float:
            return -np.inf if cands[i]["operator_gain"] is None else -cands[i]["operator_gain"]

        chosen = [i for i, slot in zip(e["chosen"], e["slots"], strict=True) if slot == "invisible"]
        assert [key(i) for i in chosen] == sorted(key(i) for i in chosen)
        assert all(key(i) >= max(key(j) for j in chosen) for i in pool if i not in chosen) if chosen else True
        checked += any(cands[i]["operator_gain"] is not None for i in chosen)
        raced |= {cands[i]["label"].split(":")[0] for i in e["chosen"]}
    assert checked


def test_a_log_of_another_simulator_version_is_not_resumed(tmp_path):
    """Runs of two simulator versions differ: a search written by another version (or by version 1, before the
    log said) stops at once with one line instead of mixing its stored runs with new ones."""
    from sim.version import SIMULATOR_VERSION

    config = SearchConfig(**{**SMALL, "budget": 8, "test_runs": 0})
    search(config, tmp_path)
    path = tmp_path / "events.jsonl"
    lines = path.read_text().splitlines()
    start = json.loads(lines[0])
    assert start["simulator"] == SIMULATOR_VERSION and read_config(tmp_path) == config
    del start["simulator"]
    path.write_text("\n".join([json.dumps(start), *lines[1:]]) + "\n")
    with pytest.raises(PfsmError, match="simulator version 1, and this pfsm's is"):
        read_config(tmp_path)
    with pytest.raises(PfsmError, match="simulator version 1"):
        search(config, tmp_path)
