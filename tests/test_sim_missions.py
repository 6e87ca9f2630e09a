"""Missions: objectives on scripted positions, credit, arena geometry, the registry."""

from __future__ import annotations

import numpy as np
import pytest

from sim.errors import MissionError
from sim.missions import get_mission, mission_names
from sim.missions.base import BLACK, GRAY, WHITE


def test_registry():
    assert mission_names() == ["aac", "aggregation", "cfa", "foraging", "lcn", "shelter", "spc"]
    with pytest.raises(MissionError, match="aac, aggregation, cfa, foraging, lcn, shelter, spc"):
        get_mission("forage")
    for name in mission_names():
        assert get_mission(name).name == name


def test_arena_geometry():
    arena = get_mission("foraging").arena
    walls = [w for w in arena.walls if w.boundary]
    assert len(walls) == 12
    for w in walls:
        assert np.hypot(*w.center) == pytest.approx(1.231)
        assert w.length == pytest.approx(0.66) and w.height == pytest.approx(0.08)
        corners = np.array(w.corners())
        assert np.ptp(np.hypot(corners[:, 0], corners[:, 1])) < 0.01  # a side of the dodecagon
    # flat sides face +-x and +-y
    centres = {(round(w.center[0], 3), round(w.center[1], 3)) for w in walls}
    assert {(1.231, 0.0), (-1.231, 0.0), (0.0, 1.231), (0.0, -1.231)} <= centres
    assert arena.light.position == (0.0, -1.25, 0.75) and arena.light.intensity == 5.0
    floor = arena.floor_at([0.0, 0.75, -0.75, 0.0, 0.89, 0.91], [0.0, 0.0, 0.1, -0.7, 0.0, 0.0])
    np.testing.assert_array_equal(floor, [GRAY, BLACK, BLACK, WHITE, BLACK, GRAY])
    shelter = get_mission("shelter").arena
    assert len(shelter.walls) == 15 and shelter.light.position == (0.0, 1.5, 0.4)
    assert shelter.floor_at([0.0], [0.0])[0] == WHITE
    assert get_mission("aggregation").arena.light is None


def test_foraging_objective_and_credit():
    run = get_mission("foraging").start(2)
    path = [((0.0, 0.75), (0.0, 0.0)),  # robot 1 on the food
            ((0.0, 0.4), (0.0, -0.3)),
            ((0.0, 0.0), (-0.7, -0.7)),  # robot 1 (carrying) enters the nest; robot 0 (empty) too
            ((0.0, 0.0), (-0.7, -0.7)),
            ((-0.75, 0.0), (0.0, 0.0)),  # robot 0 picks an item
            ((0.0, 0.0), (-0.6, -0.6))]  # robot 0 delivers at y = -0.6 exactly
    out = [run.step(np.array(x), np.array(y)) for x, y in path]
    assert [o for o, _ in out] == [0, 0, 1, 1, 1, 2]
    credits = np.array([c for _, c in out])
    np.testing.assert_array_equal(credits[:, 1], [0, 0, 1, 0, 0, 0])
    np.testing.assert_array_equal(credits[:, 0], [0, 0, 0, 0, 0, 1])


def test_shelter_objective_and_credit():
    run = get_mission("shelter").start(3)
    o1, c1 = run.step(np.array([0.0, 0.25, 0.5]), np.array([0.0, 0.05, 0.0]))
    assert o1 == 2 and list(c1) == [1, 1, 0]
    o2, c2 = run.step(np.array([0.0, 0.31, 0.0]), np.array([0.0, 0.0, 0.08]))
    assert o2 == 3 and list(c2) == [1, 0, 0]


def test_aggregation_objective_and_credit():
    run = get_mission("aggregation").start(20)
    x = np.full(20, 0.0)
    y = np.zeros(20)
    x[:5] = 0.55 + np.linspace(-0.2, 0.2, 5)  # 5 on spot 1
    x[5:8] = -0.55  # 3 on spot 2
    o, c = run.step(x, y)
    assert o == pytest.approx(0.25) and c.sum() == pytest.approx(0.25)
    assert np.all(c[:5] == 0.05) and np.all(c[5:] == 0.0)
    x[8:14] = -0.55 + 0.1  # now 9 on spot 2: it wins, the robots of spot 1 lose their credit
    o2, c2 = run.step(x, y)
    assert o2 == pytest.approx(0.45) and c2.sum() == pytest.approx(0.45 - 0.25)
    assert np.all(c2[:5] == -0.05) and np.all(c2[5:14] == 0.05)
    x[8:14] = 0.0
    x[14:16] = 0.55  # 7 vs 3
    o3, c3 = run.step(x, y)
    assert o3 == pytest.approx(0.35) and c3.sum() == pytest.approx(0.35 - 0.45)
