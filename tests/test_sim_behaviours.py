"""Behaviour modules: the wheel law, exploration's turning, stop, phototaxis, attraction."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.behaviours import Controller, wheels_from_vector
from sim.engine import Simulation
from sim.fsm import parse_fsm
from sim.missions.base import ARENA_APOTHEM, ARENA_WALL_THICKNESS
from sim.sensors import MAX_SPEED, SENSOR_DIRS

FACE = ARENA_APOTHEM - ARENA_WALL_THICKNESS / 2


def test_wheels_from_vector():
    d = np.array([1 + 0j, 1j, -1j, -1 + 0j, 0.05 + 0.05j, 1 + 1j])
    w = wheels_from_vector(d) / MAX_SPEED
    np.testing.assert_allclose(w, [[1, 1], [0, 1], [1, 0], [1, -1], [1, 1], [math.sqrt(0.5), 1]], atol=1e-12)


@pytest.mark.parametrize("behaviour", [2, 3, 4, 5])
def test_behave_kernel_matches_wheel_law(behaviour):
    """The compiled behaviours equal d = cL L + cV V1 + cP P through `wheels_from_vector`."""
    param = {4: " --att0 3.7", 5: " --rep0 2.9"}.get(behaviour, "")
    fsm = parse_fsm(f"--nstates 1 --s0 {behaviour}{param}")
    rng = np.random.default_rng(0)
    R = 50
    ctl = Controller(fsm, R)
    prox = rng.uniform(0, 1, (R, 8)) * (rng.uniform(size=(R, 1)) < 0.5)
    light = rng.uniform(0, 0.4, (R, 8))
    rab = rng.normal(0, 0.05, (R, 2))
    wheels, *_ = ctl.step(prox, light, rab, np.zeros(R, np.uint8), np.ones(R, np.uint8), np.full(R, 0.5), rng)
    p = prox @ SENSOR_DIRS
    p = np.where(np.abs(p) > 1, p / np.maximum(np.abs(p), 1), p)
    s = light @ SENSOR_DIRS
    lv = np.where((light > 0.2).any(axis=1), s / np.maximum(np.abs(s), 1e-300), 0)
    v1 = rab[:, 0] + 1j * rab[:, 1]
    alpha = {4: 3.0, 5: 2.0}.get(behaviour, 0.0)  # truncated to uint8
    d = {2: lv - 5 * p, 3: -lv - 5 * p, 4: alpha * v1 - 6 * p, 5: -alpha * alpha * v1 - 5 * p}[behaviour]
    np.testing.assert_allclose(wheels, wheels_from_vector(d), atol=1e-12)


def test_exploration_turns_away_from_a_wall():
    # facing the +x wall, slightly to the left of its normal: the wall is on the robot's right
    x0 = FACE - 0.035 - 0.012
    sim = Simulation("--nstates 1 --s0 0 --rwm0 20", "aggregation", 3, robots=1, poses=([x0], [0.0], [0.3]))
    headings, xs = [], []
    for _ in range(60):
        sim.tick()
        headings.append(sim.world.theta[0])
        xs.append(sim.world.x[0])
    turning = np.nonzero(np.diff(headings) > 0.2)[0]
    assert turning.size, "the robot never turned"
    assert not np.any(np.diff(headings)[: turning[0]] < -0.2)  # its first turn is to the left
    assert max(xs) < FACE - 0.035 + 1e-3  # never inside the wall
    assert min(xs) < x0 - 0.1  # and it went away from it


def test_exploration_resumes_straight_after_turning():
    sim = Simulation("--nstates 1 --s0 0 --rwm0 1", "aggregation", 0, robots=1, poses=([0.0], [0.0], [0.0]))
    for _ in range(20):
        sim.tick()
    # free space: straight at up to 12 cm/s (0.24 m in 20 steps, minus the start-up ramp); sensor noise
    # alone can trigger a rare one-step turn (|P| >= 0.1), as in ARGoS
    assert sim.world.x[0] > 0.15


def test_stop_does_not_move():
    poses = ([0.1, -0.3], [0.2, 0.5], [1.0, -2.0])
    sim = Simulation("--nstates 1 --s0 1", "foraging", 0, robots=2, poses=poses)
    for _ in range(50):
        sim.tick()
    np.testing.assert_allclose(sim.poses(), np.array(poses).T, atol=1e-12)


def test_phototaxis_approaches_the_light():
    # foraging light at (0, -1.25): starting at y = 0.6 facing away from it
    sim = Simulation("--nstates 1 --s0 2", "foraging", 0, robots=1, poses=([0.2], [0.6], [math.pi / 2]))
    for _ in range(200):
        sim.tick()
    assert sim.world.y[0] < -0.9  # reached the wall below the light
    anti = Simulation("--nstates 1 --s0 3", "foraging", 0, robots=1, poses=([0.2], [0.0], [-math.pi / 2]))
    for _ in range(150):
        anti.tick()
    assert anti.world.y[0] > 0.8


def test_attraction_brings_two_robots_together():
    poses = ([-0.25, 0.25], [0.0, 0.05], [math.pi / 2, -math.pi / 2])
    attract = Simulation("--nstates 1 --s0 4 --att0 5", "aggregation", 1, robots=2, poses=poses)
    for _ in range(300):
        attract.tick()
    assert abs(attract.world.z[0] - attract.world.z[1]) < 0.15
    repel = Simulation("--nstates 1 --s0 5 --rep0 5", "aggregation", 1, robots=2, poses=poses)
    for _ in range(300):
        repel.tick()
    assert abs(repel.world.z[0] - repel.world.z[1]) > 0.6
