"""Simulated traces: consistent with the FSM, reproducible, the same serial and parallel."""

from __future__ import annotations

import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import sim
from sim import SimJob, derive_seeds, run_job, run_many, simulate
from sim.engine import initial_poses
from sim.errors import FSMError, MissionError
from sim.fsm import parse_fsm, target_table
from sim.missions import get_mission
from sim.sensors import WallSet

DATA = Path(__file__).parent / "data"
FSMS = [line for name in ("chocolate_foraging_elites.txt", "chocolate_foraging_variants.txt")
        for line in (DATA / name).read_text().splitlines() if line.strip()]
MISSIONS = ["aggregation", "foraging", "shelter", "aac", "cfa", "lcn", "spc"]


def check_trace(trace, fsm) -> None:
    """Every recorded transition is legal; entry steps check nothing; state[t+1] == next_state[t]."""
    targets = target_table(fsm)
    n_out = np.array([len(s.transitions) for s in fsm.states])
    st, nx, ck, fi = (trace.state.astype(int), trace.next_state.astype(int), trace.checked, trace.fired.astype(int))
    assert np.all(st[:, 0] == 0) and not ck[:, 0].any()
    np.testing.assert_array_equal(st[:, 1:], nx[:, :-1])
    entry = np.zeros_like(ck)
    entry[:, 0] = True
    entry[:, 1:] = st[:, 1:] != st[:, :-1]
    np.testing.assert_array_equal(ck, ~entry)  # checked exactly on non-entry steps
    assert np.all(fi[~ck] == -1) and np.all(nx[~ck] == st[~ck])
    fired = fi >= 0
    assert np.all(fi[fired] < n_out[st[fired]])
    np.testing.assert_array_equal(nx[fired], targets[st[fired], fi[fired]])
    np.testing.assert_array_equal(nx[~fired], st[~fired])
    assert trace.neighbours.max() <= trace.robots - 1 and set(np.unique(trace.ground)) <= {0, 1, 2}


@pytest.mark.parametrize("mission", MISSIONS)
def test_every_reference_fsm_runs(mission):
    for k, text in enumerate(FSMS):
        fsm = parse_fsm(text)
        result = simulate(fsm, mission, k, steps=40, robots=8)
        check_trace(result.trace, fsm)
        assert result.trace.state.shape == (8, 40)
        assert result.score == result.objective[-1]


@pytest.mark.parametrize("mission", MISSIONS)
def test_reward_and_credit(mission):
    fsm = FSMS[0]  # FSM 455, 5 states
    result = simulate(fsm, mission, 5, steps=300)
    check_trace(result.trace, parse_fsm(fsm))
    assert result.reward.sum() == pytest.approx(result.score)
    np.testing.assert_allclose(result.credit.sum(axis=0), result.reward, atol=1e-12)
    assert result.credit.shape == (20, 300) and result.objective.shape == (300,)
    assert result.trace.credit is result.credit and result.trace.seed == 5


def test_long_trace_consistency():
    fsm = parse_fsm(FSMS[1])
    check_trace(simulate(fsm, "foraging", 2, steps=600).trace, fsm)


def test_same_seed_same_run():
    a = simulate(FSMS[2], "shelter", 42, steps=200, record_poses=True)
    b = simulate(FSMS[2], "shelter", 42, steps=200, record_poses=True)
    for name in ("state", "next_state", "checked", "fired", "neighbours", "ground", "poses", "credit", "objective"):
        np.testing.assert_array_equal(getattr(a.trace, name), getattr(b.trace, name))
    assert a.trace.poses.shape == (200, 20, 3) and a.trace.poses.dtype == np.float32
    c = simulate(FSMS[2], "shelter", 43, steps=200, record_poses=True)
    assert not np.array_equal(a.trace.poses, c.trace.poses)


def test_serial_equals_parallel():
    seeds = derive_seeds(7, 4)
    done = []
    serial = run_many(FSMS[0], "foraging", seeds, steps=150, progress=done.append)
    parallel = run_many(FSMS[0], "foraging", seeds, steps=150, workers=2)
    assert done == [1, 2, 3, 4]
    for name in ("state", "next_state", "checked", "fired", "neighbours", "ground", "scores", "credit", "seeds"):
        np.testing.assert_array_equal(getattr(serial, name), getattr(parallel, name))
    assert serial.runs == 4 and list(serial.seeds) == seeds
    assert serial.fsm == str(parse_fsm(FSMS[0])) and serial.mission == "foraging"
    one = simulate(FSMS[0], "foraging", seeds[2], steps=150)
    np.testing.assert_array_equal(one.trace.state, serial.state[2])


def test_jobs_and_seeds():
    job = SimJob(FSMS[3], "aggregation", 3, steps=20, robots=5)
    assert pickle.loads(pickle.dumps(job)) == job
    trace = run_job(job)
    assert trace.state.shape == (5, 20) and trace.seed == 3
    seeds = derive_seeds(1, 5)
    assert seeds == derive_seeds(1, 5) and len(set(seeds)) == 5 and seeds[:3] == derive_seeds(1, 3)
    assert all(0 <= s < 2 ** 63 for s in seeds)


def test_bad_input():
    with pytest.raises(FSMError):
        simulate("--nstates 1 --s0 7", "foraging", 0, steps=5)
    with pytest.raises(MissionError, match="valid missions"):
        simulate("--nstates 1 --s0 1", "nowhere", 0, steps=5)
    with pytest.raises(MissionError):
        simulate("--nstates 1 --s0 1", "foraging", 0, steps=0)
    with pytest.raises(MissionError):
        simulate("--nstates 1 --s0 1", "foraging", 0, robots=0)
    with pytest.raises(MissionError, match="allowed range"):
        simulate("--nstates 1 --s0 1", "foraging", 0, robots=300, steps=1)
    walls = WallSet.from_walls(get_mission("foraging").arena.walls)
    with pytest.raises(MissionError, match="cannot place"):
        initial_poses(np.random.default_rng(0), 50, walls, radius=0.1)


def test_lazy_engine_import():
    code = ("import sys, sim, sim.fsm, sim.trace, sim.missions; "
            "assert 'pymunk' not in sys.modules and 'numba' not in sys.modules; "
            "sim.simulate; assert 'pymunk' in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=Path(__file__).parents[1])
    assert sim.RunResult is not None


def test_sanity_aggregation():
    """Attraction + stop on black aggregates more than a random walk (score and clustering)."""
    walk = "--nstates 1 --s0 0 --rwm0 50"
    attract = "--nstates 2 --s0 4 --att0 5 --n0 1 --n0x0 0 --c0x0 0 --p0x0 1 --s1 1 --n1 1 --n1x0 0 --c1x0 1 --p1x0 0.1"
    scores = {}
    spread = {}
    for name, fsm in (("walk", walk), ("attract", attract)):
        runs = [simulate(fsm, "aggregation", s, steps=800, record_poses=True) for s in (1, 2)]
        scores[name] = np.mean([r.score for r in runs])
        xy = np.concatenate([r.trace.poses[-1, :, :2] for r in runs])
        d = np.hypot(*(xy[:20, None, :] - xy[None, :20, :]).transpose(2, 0, 1))
        np.fill_diagonal(d, np.inf)
        spread[name] = d.min(axis=1).mean()  # mean nearest-neighbour distance, run 1
    assert scores["attract"] > scores["walk"] + 0.1
    assert spread["attract"] < spread["walk"]


def test_sanity_foraging_random_walk_delivers():
    result = simulate("--nstates 1 --s0 0 --rwm0 50", "foraging", 1, steps=2500)
    assert result.score >= 1


def test_run_many_on_a_given_executor():
    from concurrent.futures import ProcessPoolExecutor

    seeds = derive_seeds(3, 3)
    serial = run_many(FSMS[4], "shelter", seeds, steps=60, robots=10)
    with ProcessPoolExecutor(2) as pool:
        other = run_many(FSMS[4], "shelter", seeds, steps=60, robots=10, executor=pool)
    np.testing.assert_array_equal(serial.state, other.state)
    np.testing.assert_array_equal(serial.scores, other.scores)


def test_simulations_in_threads_are_safe_and_identical():
    """Before `PhysicsWorld.close`, bodies freed by the garbage collector while another thread stepped
    its space aborted the interpreter ("Chipmunk error"); this loop reproduced it every time."""
    from concurrent.futures import ThreadPoolExecutor

    seeds = derive_seeds(3, 12)
    serial = run_many(FSMS[4], "shelter", seeds, steps=200, robots=10)
    for _ in range(4):
        with ThreadPoolExecutor(3) as pool:
            other = run_many(FSMS[4], "shelter", seeds, steps=200, robots=10, executor=pool)
        np.testing.assert_array_equal(serial.state, other.state)
        np.testing.assert_array_equal(serial.scores, other.scores)


def test_statistics_match_argos_trace_of_fsm_455():
    """Our traces of FSM 455 in foraging look like ARGoS's: state occupancy, neighbours, ground, score.

    The median over 6 runs: FSM 455 has a rarer mode in which the swarm stays in attraction (state 0)
    for half the run and scores about 28 (1 of pfsm's seeds 0..5); ARGoS's one run is of the usual mode."""
    from sim.trace import load_automode_history

    argos = load_automode_history(DATA / "argos_455_seed1_objlog.txt.gz")
    ours = run_many(argos.fsm, "foraging", derive_seeds(0, 6))

    def stats(t):
        return (np.bincount(t.state.ravel(), minlength=5) / t.state.size, t.neighbours.mean(),
                np.bincount(t.ground.ravel(), minlength=3) / t.ground.size, (t.fired >= 0).sum() / t.checked.sum())

    per_run = [stats(ours.run(k)) for k in range(ours.runs)]
    occ_a, n_a, g_a, f_a = stats(argos)
    occ_o = np.median([s[0] for s in per_run], axis=0)
    n_o = float(np.median([s[1] for s in per_run]))
    g_o = np.median([s[2] for s in per_run], axis=0)
    f_o = float(np.median([s[3] for s in per_run]))
    np.testing.assert_allclose(occ_o, occ_a, atol=0.03)
    assert n_o == pytest.approx(n_a, rel=0.15)
    np.testing.assert_allclose(g_o, g_a, atol=0.02)
    assert f_o == pytest.approx(f_a, abs=0.03)
    assert 25 <= ours.mean_score <= 70  # ARGoS: 47 for this seed; ours 33-52 over seeds 0-5
