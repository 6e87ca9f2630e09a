"""E-puck sensors against hand-computed geometry; the compiled kernel against the numpy reference."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim import sensors as S
from sim.engine import Simulation
from sim.missions.base import ARENA_APOTHEM, ARENA_WALL_THICKNESS, WHITE, Arena, Disc

STOP = "--nstates 1 --s0 1"
FACE = ARENA_APOTHEM - ARENA_WALL_THICKNESS / 2  # inner face of the +x wall


def draws(robots: int, noise: float = 0.5, loss: float = 0.99) -> np.ndarray:
    """Kernel draws: 0.5 means no sensor noise; a loss draw >= 0.85 keeps the message."""
    return np.concatenate([np.full(robots * 19, noise), np.full(robots * robots, loss), np.full(robots, 0.5)])


def sim_at(mission: str, x, y, theta, seed: int = 0) -> Simulation:
    sim = Simulation(STOP, mission, seed, robots=len(x), poses=(x, y, theta))
    sim.sense(draws(len(x)))
    return sim


def formula(d: float) -> float:
    return min(max(298.701 * d * d - 36.8961 * d + 1.08212, 0.0), 1.0)


@pytest.mark.parametrize("d", [0.0, 0.005, 0.01, 0.02, 0.03, 0.045])
def test_proximity_wall_at_known_distance(d):
    # sensor 2 (labelled 90 degrees) casts its ray at 101.25 degrees, as ARGoS's ring: turned by -101.25 degrees,
    # it looks straight at the +x wall
    x = FACE - S.PROX_RING_RADIUS - d
    sim = sim_at("aggregation", [x], [0.0], [-float(S.PROX_RAY_ANGLES[2])])
    assert sim.prox[0, 2] == pytest.approx(formula(d), abs=1e-9)
    ref = S.proximity(sim.world.z, sim.world.h, sim.walls, S.pair_distances(sim.world.z))
    assert ref[0, 2] == pytest.approx(formula(d), abs=1e-9)
    assert sim.prox[0, 6] == 0.0  # sensor 6 (labelled 270, its ray at 281.25 degrees) looks away from the wall


def test_proximity_beyond_range_and_other_robot():
    sim = sim_at("aggregation", [0.0], [0.0], [0.0])
    assert np.all(sim.prox == 0.0)
    # a robot 3 cm ahead of sensor 0's ray origin, on its ray (at 11.25 degrees; the reading is labelled 17)
    a = float(S.PROX_RAY_ANGLES[0])
    centre = (S.PROX_RING_RADIUS + 0.03 + S.ROBOT_RADIUS) * np.array([math.cos(a), math.sin(a)])
    sim = sim_at("aggregation", [0.0, centre[0]], [0.0, centre[1]], [0.0, 0.0])
    assert sim.prox[0, 0] == pytest.approx(formula(0.03), abs=1e-9)


def test_proximity_noise_is_uniform_and_clipped():
    sim = Simulation(STOP, "aggregation", 0, robots=1, poses=([0.0], [0.0], [0.0]))
    values = []
    for k in range(200):
        sim.sense(draws(1, noise=(k + 0.5) / 200))
        values.append(sim.prox[0, 0])
    values = np.array(values)
    assert values.min() == 0.0 and values.max() == pytest.approx(0.05, abs=1e-3)
    assert np.count_nonzero(values == 0.0) == 100  # the negative half is clipped to 0


def light_reading(dist: float, dtheta: float) -> float:
    return math.exp(-2 * dist) * (1 - 2 * abs(dtheta) / math.pi) if abs(dtheta) < math.pi / 2 else 0.0


def test_light_towards_and_away():
    # foraging light at (0, -1.25, 0.75), intensity 5; robot at the centre
    dist = math.sqrt(1.25 ** 2 + 0.75 ** 2) / 5
    facing = sim_at("foraging", [0.0], [0.0], [-math.pi / 2])  # heading towards the light
    expected = [light_reading(dist, a) for a in np.deg2rad([17, 50, 90, 150, 150, 90, 50, 17])]
    np.testing.assert_allclose(facing.light[0], expected, atol=1e-9)
    away = sim_at("foraging", [0.0], [0.0], [math.pi / 2])
    assert np.all(away.light[0, [0, 1, 2, 5, 6, 7]] == 0.0)
    assert away.light[0, 3] == pytest.approx(light_reading(dist, math.radians(30)), abs=1e-9)
    # L points at the light: ahead when facing it, behind when facing away
    assert np.angle(S.light_vector(facing.light)[0]) == pytest.approx(0.0, abs=1e-9)
    assert abs(np.angle(S.light_vector(away.light)[0])) == pytest.approx(math.pi, abs=1e-9)
    assert np.all(sim_at("aggregation", [0.0], [0.0], [0.0]).light == 0.0)  # no light


def test_light_occluded_by_tall_wall_and_by_robot():
    # shelter light at (0, 1.5, 0.4): behind the 0.2 m back wall the ray is blocked
    behind = sim_at("shelter", [0.0], [-0.2], [math.pi / 2])
    assert np.all(behind.light == 0.0)
    front = sim_at("shelter", [0.0], [0.3], [math.pi / 2])
    assert front.light[0].max() > 0.2
    # foraging: a robot 8 cm towards the light blocks it (the ray is still below 7.6 cm there)
    both = sim_at("foraging", [0.0, 0.0], [0.0, -0.08], [0.0, 0.0])
    assert np.all(both.light[0] == 0.0) and both.light[1].max() > 0.2
    # the 8 cm high arena walls never block the high foraging light
    near_wall = sim_at("foraging", [0.0], [-1.15], [0.0])
    assert near_wall.light[0].max() > 0.2


def test_ground_classes_and_history():
    hist = S.GroundHistory(1)
    for _ in range(3):
        assert hist.push(np.zeros((1, 3)))[0] == 1  # 3, 6, 9 black values: still gray
    hist2 = S.GroundHistory(1)
    hist2.push(np.array([[0.0, 0.0, 0.5]]))
    for _ in range(3):
        cls = hist2.push(np.zeros((1, 3)))
    assert cls[0] == 0  # 2 + 9 = 11 values < 0.03: black
    hist3 = S.GroundHistory(1)
    hist3.push(np.array([[0.0, 0.5, 0.5]]))
    for _ in range(3):
        cls = hist3.push(np.zeros((1, 3)))
    assert cls[0] == 1  # 1 + 9 = 10 values: not more than 10, gray
    hist4 = S.GroundHistory(1)
    for _ in range(4):
        cls = hist4.push(np.ones((1, 3)))
    assert cls[0] == 2
    # the kernel: a robot on the aggregation spot reads black after 4 steps, not before
    sim = Simulation(STOP, "aggregation", 0, robots=1, poses=([0.55], [0.0], [0.0]))
    classes = []
    for _ in range(5):
        sim.sense(draws(1))
        classes.append(int(sim.ground_class[0]))
        sim.t += 1
    assert classes == [1, 1, 1, 0, 0]
    assert np.all(sim.ground_values == 0.0)


def test_ground_sensor_positions():
    arena = Arena(walls=(), patches=(Disc((0.03, 0.009), 0.002, WHITE),))
    values = S.ground(np.array([0j]), np.array([1 + 0j]), arena)
    np.testing.assert_array_equal(values, [[0.5, 0.5, 1.0]])  # the left sensor is at (0.03, 0.009)


def test_rab_range_and_walls():
    sim = sim_at("aggregation", [0.0, 0.69], [0.0, 0.0], [0.0, 0.0])
    assert sim.received[0, 1] and sim.received[1, 0]
    np.testing.assert_array_equal(sim.neighbours, [1, 1])
    sim = sim_at("aggregation", [0.0, 0.71], [0.0, 0.0], [0.0, 0.0])
    assert not sim.received.any()
    # shelter back wall (0.2 m high) between the robots
    sim = sim_at("shelter", [0.0, 0.0], [-0.2, 0.0], [0.0, 0.0])
    assert not sim.received.any()
    sim = sim_at("shelter", [0.0, 0.0], [0.2, 0.4], [0.0, 0.0])
    assert sim.received[0, 1] and sim.received[1, 0]  # both in front of the opening
    # a third robot on the line of sight blocks it
    sim = sim_at("aggregation", [0.0, 0.2, 0.4], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    assert not sim.received[0, 2] and sim.received[0, 1] and sim.received[1, 2]


def test_rab_range_bearing_and_buffer():
    # receiver facing +y; sender 0.3 m ahead-left, at 45 degrees in the receiver's frame
    d = 0.3
    sx, sy = -d * math.sin(math.pi / 4), d * math.cos(math.pi / 4)
    sim = sim_at("aggregation", [0.0, sx], [0.0, sy], [math.pi / 2, 0.0])
    weight = 1 / (1 + (100 * d - 7))
    expected = weight * np.array([math.cos(math.pi / 4), math.sin(math.pi / 4)])
    np.testing.assert_allclose(sim.rab_vector[0], expected, atol=1e-12)
    # buffer: kept for 10 steps, each copy counted; nothing new received afterwards
    for k in range(1, 12):
        sim.t += 1
        sim.sense(draws(2, loss=0.99 if k < 3 else 0.0))
        copies = min(k + 1, 3) if k < 10 else max(0, 3 - (k - 9))
        np.testing.assert_allclose(sim.rab_vector[0], copies * expected, atol=1e-12)
        assert sim.neighbours[0] == (1 if k < 3 else 0)


def test_rab_loss_rate():
    sim = Simulation(STOP, "aggregation", 7, robots=2, poses=([0.0, 0.3], [0.0, 0.0], [0.0, 0.0]))
    got = 0
    trials = 2000
    for _ in range(trials):
        sim.sense()
        got += int(sim.received[0, 1]) + int(sim.received[1, 0])
    assert got / (2 * trials) == pytest.approx(1 - S.RAB_LOSS, abs=0.02)


@pytest.mark.parametrize("mission", ["aggregation", "foraging", "shelter"])
def test_kernel_matches_numpy_reference(mission):
    rng = np.random.default_rng(3)
    sim = Simulation(STOP, mission, 11, robots=30)
    for _ in range(10):  # random clustered configurations, near walls too
        x = rng.uniform(-1.1, 1.1, 30) * rng.uniform(0.3, 1.0)
        y = rng.uniform(-1.1, 1.1, 30) * rng.uniform(0.3, 1.0)
        theta = rng.uniform(-math.pi, math.pi, 30)
        sim.world.x[:] = x
        sim.world.y[:] = y
        sim.world.theta[:] = theta
        sim.rab_buffer[:] = 0.0
        sim.sense(draws(30))
        z, h = x + 1j * y, np.exp(1j * theta)
        dist = S.pair_distances(z)
        np.testing.assert_allclose(sim.prox, S.proximity(z, h, sim.walls, dist), atol=1e-9)
        np.testing.assert_allclose(sim.light, S.light(z, h, sim.arena.light, sim.walls, dist), atol=1e-9)
        np.testing.assert_allclose(sim.ground_values, S.ground(z, h, sim.arena), atol=1e-12)
        received = S.rab_receive(z, dist, sim.rab_walls)
        np.testing.assert_array_equal(sim.received, received)
        np.testing.assert_array_equal(sim.neighbours, received.sum(axis=1))
        v = S.rab_vector(z, h, dist, received)
        np.testing.assert_allclose(sim.rab_vector[:, 0] + 1j * sim.rab_vector[:, 1], v, atol=1e-9)


def test_proximity_rays_are_argos_ring_and_readings_keep_their_labels():
    """argos3-epuck's epuck_entity.cpp: AddSensorRing(..., start angle pi / 16, ..., 8 sensors): rays at
    11.25 + 45 k degrees; the readings' angles (ci_epuck_proximity_sensor.cpp: PI / 10.5884 = 17 degrees, ...)
    stay those the controller sums over."""
    np.testing.assert_allclose(np.degrees(S.PROX_RAY_ANGLES), 11.25 + 45.0 * np.arange(8))
    np.testing.assert_allclose(np.degrees(S.SENSOR_ANGLES), [17, 50, 90, 150, 210, 270, 310, 343])
    assert math.degrees(math.pi / 10.5884) == pytest.approx(17.0, abs=0.01)
    # a robot straight ahead, 2 cm from the ray origins: the ring's ray 0 (11.25 degrees) hits it and its ray 7
    # (-33.75) passes by; rays at the labels (+-17 degrees) would both hit it, rays 0 and 7
    sim = sim_at("aggregation", [0.0, S.PROX_RING_RADIUS + 0.02 + S.ROBOT_RADIUS], [0.0, 0.0], [0.0, 0.0])
    seen = np.flatnonzero(sim.prox[0] > 0)
    ref = S.proximity(sim.world.z, sim.world.h, sim.walls, S.pair_distances(sim.world.z))
    np.testing.assert_allclose(sim.prox[0], ref[0], atol=1e-12)
    assert seen.tolist() == [0]
