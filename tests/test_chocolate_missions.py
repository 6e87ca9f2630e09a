"""The Chocolate missions AAC, CFA, LCN and SPC: objectives by known answers (hand-placed robots, values by
hand), the exact coverage geometry against brute force, and each mission through the engine."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.engine import Simulation, simulate
from sim.missions import cfa as CFA
from sim.missions import get_mission
from sim.missions import lcn as LCN
from sim.missions import spc as SPC
from sim.missions._coverage import components, largest_component, mean_capped_distance, union_area_in_disc

STOP = "--nstates 1 --s0 1"  # the stop behaviour: hand-placed robots stay where they are put


def lens_union(r: float, d: float) -> float:
    """Area of two discs of radius r whose centres are d < 2r apart (the lens counted once)."""
    lens = 2 * r * r * math.acos(d / (2 * r)) - d / 2 * math.sqrt(4 * r * r - d * d)
    return 2 * math.pi * r * r - lens


def step(mission: str, x, y) -> tuple[float, np.ndarray]:
    run = get_mission(mission).start(len(x))
    return run.step(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))


# --- AAC ----------------------------------------------------------------------------------------------------------

def test_aac_counts_the_black_spot_edge_included_each_step():
    run = get_mission("aac").start(4)
    # on the centre, exactly on the edge (0.3 from (0, 0.6) in floating point, as ARGoS computes the length),
    # just outside, on the white spot
    x = np.array([0.0, 0.3, 0.3 + 1e-9, 0.0])
    y = np.array([0.6, 0.6, 0.6, -0.6])
    o1, c1 = run.step(x, y)
    o2, c2 = run.step(x, y)
    assert (o1, o2) == (2.0, 4.0)
    assert c1.tolist() == c2.tolist() == [1.0, 1.0, 0.0, 0.0]


def test_aac_floor_and_light():
    arena = get_mission("aac").arena
    assert arena.floor_at([0.0, 0.0, 0.0, 0.0], [0.6, 0.89, -0.6, 0.0]).tolist() == [0.0, 0.0, 1.0, 0.5]
    assert arena.light.position == (0.0, -1.5, 0.4) and arena.light.intensity == 3.0


# --- CFA ----------------------------------------------------------------------------------------------------------

def test_cfa_no_robot_off_the_forbidden_areas_scores_0():
    """Every robot on a black disc: d = 2.5 everywhere, F = max(0, 100 (2.5 - 2.5)) = 0."""
    assert step("cfa", [0.5, 0.5, -0.5, 0.2], [0.5, -0.5, 0.0, 0.5])[0] == pytest.approx(0.0, abs=1e-9)


def test_cfa_one_robot_at_the_centre():
    """One robot at the origin: d(p) = r with r ~ U(0, 1.2), so E[d] = 0.6 exactly and F = 190 (the midpoint rule in
    r is exact for a linear function)."""
    assert step("cfa", [0.0], [0.0])[0] == pytest.approx(190.0, abs=1e-9)


def test_cfa_expected_distance_against_the_loop_functions_sampling():
    """The midpoint rule against 10^6 points drawn as ChocolateCFALoopFunction draws them (r ~ U(0, 1.2),
    a ~ U(0, 2 pi)), with the intended sum: within 0.05 of F (ARGoS's own 10,000 points: +-0.1)."""
    rng = np.random.default_rng(3)
    x, y = rng.uniform(-0.9, 0.9, 12), rng.uniform(-0.9, 0.9, 12)
    r, a = rng.uniform(0, 1.2, 1_000_000), rng.uniform(0, 2 * math.pi, 1_000_000)
    keep = np.ones(12, bool)
    for cx, cy in CFA.FORBIDDEN:
        keep &= (x - cx) ** 2 + (y - cy) ** 2 > 0.09
    d = np.full(r.size, 2.5)
    for rx, ry in zip(x[keep], y[keep], strict=True):
        d = np.minimum(d, np.hypot(r * np.cos(a) - rx, r * np.sin(a) - ry))
    assert CFA.coverage(x, y) == pytest.approx(100 * (2.5 - d.mean()), abs=0.05)


def test_cfa_export_warns_about_the_upstream_bug():
    assert "fTotalDistance" in get_mission("cfa").argos_warning


# --- LCN ----------------------------------------------------------------------------------------------------------

def test_lcn_two_robots_03_apart_cover_two_overlapping_discs():
    assert step("lcn", [0.0, 0.3], [0.0, 0.0])[0] == pytest.approx(lens_union(0.25, 0.3), abs=1e-12)


def test_lcn_robots_036_apart_are_two_networks_of_one():
    """0.36 > 0.35: not connected; the largest network is a tie of ones and the first (robot 0) wins."""
    assert step("lcn", [0.0, 0.36], [0.0, 0.0])[0] == pytest.approx(math.pi * 0.0625, abs=1e-12)


def test_lcn_the_largest_network_wins_and_the_disc_clips_it():
    # a chain of 3 robots along x at the arena's edge, and a pair elsewhere; only points within 1.2 m count
    x = np.array([-0.5, 1.0, 1.3, 1.6 - 0.3, -0.2])
    y = np.array([0.0, 0.0, 0.0, 0.3, 0.0])
    labels = components(x, y, 0.35)
    assert labels.tolist() == [1, 2, 2, 2, 1]  # 1.3 and (1.3, 0.3) are 0.3 apart
    chosen = largest_component(labels)
    assert chosen.tolist() == [False, True, True, True, False]
    area = LCN.network_area(x, y)
    grid = np.linspace(-1.2, 1.2, 2401)
    gx, gy = np.meshgrid(grid, grid)
    covered = np.zeros(gx.shape, bool)
    for cx, cy in zip(x[chosen], y[chosen], strict=True):
        covered |= (gx - cx) ** 2 + (gy - cy) ** 2 <= 0.0625
    covered &= gx ** 2 + gy ** 2 < 1.44
    assert area == pytest.approx(covered.sum() * 0.001 ** 2, abs=2e-3)
    assert area < 3 * math.pi * 0.0625


def test_lcn_components_are_transitive_and_numbered_in_robot_order():
    x = np.array([2.0, 0.0, 0.3, 0.6, 2.2])
    assert components(x, np.zeros(5), 0.35).tolist() == [1, 2, 2, 2, 1]


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(-1.4, 1.4), st.floats(-1.4, 1.4)), min_size=1, max_size=8))
def test_union_area_is_the_brute_force_area(centres):
    """Green's theorem over the arcs against a 1 mm grid, for any placement (outside the big disc included)."""
    cx = np.array([c[0] for c in centres])
    cy = np.array([c[1] for c in centres])
    exact = union_area_in_disc(cx, cy, 0.25, 1.2)
    h = 0.002
    grid = np.arange(-1.2 + h / 2, 1.2, h)
    gx, gy = np.meshgrid(grid, grid)
    covered = np.zeros(gx.shape, bool)
    for x, y in centres:
        covered |= (gx - x) ** 2 + (gy - y) ** 2 <= 0.0625
    covered &= gx ** 2 + gy ** 2 < 1.44
    assert exact == pytest.approx(covered.sum() * h * h, abs=4e-3)


def test_union_area_identical_and_tangent_discs():
    r = 0.25
    assert union_area_in_disc(np.zeros(3), np.zeros(3), r, 1.2) == pytest.approx(math.pi * r * r, abs=1e-12)
    assert union_area_in_disc(np.array([0.0, 0.5]), np.zeros(2), r, 1.2) == pytest.approx(2 * math.pi * r * r)
    assert union_area_in_disc(np.array([2.0]), np.zeros(1), r, 1.2) == 0.0  # wholly outside the 1.2 m disc


# --- SPC ----------------------------------------------------------------------------------------------------------

def test_spc_no_robot_on_either_area():
    objective, _ = step("spc", [0.0, 0.0], [0.9, -0.9])
    assert get_mission("spc").score(objective) == pytest.approx(0.85 / 0.08 + 0.6 / 0.06) == 20.625


def test_spc_is_minimised_and_printed_as_argos_prints_it():
    mission = get_mission("spc")
    assert mission.minimise and mission.score(-12.5) == 12.5
    assert all(not get_mission(m).minimise for m in ("aac", "cfa", "lcn", "foraging", "aggregation", "shelter"))


def test_spc_one_robot_at_the_disc_centre_does_not_cover_the_perimeter():
    """The band is 0.26..0.34 m from the disc's centre: a robot on the centre counts for nothing."""
    d_area, d_perimeter = SPC.distances(np.array([0.6]), np.array([0.0]))
    assert (d_area, d_perimeter) == pytest.approx((0.85, 0.6), abs=1e-12)


def test_spc_perimeter_robot_known_answer():
    """A robot on the perimeter itself at angle 0: d(theta) = 2 r sin(theta / 2), mean over the circle 4 r / pi
    (capped at 0.6: 2 r sin(theta/2) <= 0.6 always, since r = 0.3)."""
    _, d_perimeter = SPC.distances(np.array([0.9]), np.array([0.0]))
    assert d_perimeter == pytest.approx(4 * 0.3 / math.pi, rel=1e-4)
    # the band's bounds are included
    assert SPC.distances(np.array([0.6 + 0.34]), np.array([0.0]))[1] < 0.6
    assert SPC.distances(np.array([0.6 + 0.3401]), np.array([0.0]))[1] == pytest.approx(0.6, abs=1e-12)


def test_spc_square_known_answer():
    """A robot at the square's centre: the mean distance to a point of a square of side s from its centre is
    s (sqrt 2 + asinh 1) / 6 (none is over the 0.85 cap); the square's bounds are included."""
    s = 0.6
    d_area, _ = SPC.distances(np.array([-0.6]), np.array([0.0]))
    assert d_area == pytest.approx(s * (math.sqrt(2) + math.asinh(1)) / 6, rel=1e-3)
    assert SPC.distances(np.array([-0.3]), np.array([0.3]))[0] < 0.85  # the corner counts


def test_capped_distance_with_no_robot_is_the_cap():
    assert mean_capped_distance(*SPC.SQUARE, np.zeros(0), np.zeros(0), 0.85) == pytest.approx(0.85)


# --- through the engine -------------------------------------------------------------------------------------------

@pytest.mark.parametrize("mission", ["aac", "cfa", "lcn", "spc"])
def test_runs_default_to_120_s_and_rewards_sum_to_the_score(mission):
    run = simulate("--nstates 1 --s0 0 --rwm0 50", mission, 5, steps=None)
    assert run.objective.shape == (1200,)
    assert run.score == run.objective[-1]
    assert run.reward.sum() == pytest.approx(run.score, abs=1e-9)
    assert run.credit.sum(axis=0) == pytest.approx(run.reward, abs=1e-9)
    assert simulate("--nstates 1 --s0 0 --rwm0 50", mission, 5, steps=30).objective.shape == (30,)


@pytest.mark.parametrize("mission", ["cfa", "lcn", "spc"])
def test_final_position_objectives_are_the_final_positions_value(mission):
    """o_t is the objective of the positions at step t, so F is that of the final positions."""
    sim = Simulation(STOP, mission, 0)
    result = sim.run(20)
    value = {"cfa": CFA.coverage, "lcn": LCN.network_area, "spc": SPC.negated_score}[mission]
    assert result.score == value(sim.world.x, sim.world.y)


def test_placement_can_leave_argos_placeholder_hole():
    """`waiting` (not pfsm's default): every robot but the last redraws within 2 radii of the waiting robots."""
    from sim import sensors as S
    from sim.engine import initial_poses
    from sim.missions import get_mission

    walls = S.WallSet.from_walls(get_mission("foraging").arena.walls)
    near = 0
    for seed in range(40):
        x, y, _ = initial_poses(np.random.default_rng(seed), 20, walls, waiting=(0.4, -0.6))
        d = np.hypot(x - 0.4, y + 0.6)
        assert np.all(d[:-1] >= 2 * S.ROBOT_RADIUS)
        near += int(np.any(np.hypot(*initial_poses(np.random.default_rng(seed), 20, walls)[:2]
                                    - np.array([[0.4], [-0.6]])) < 2 * S.ROBOT_RADIUS))
    assert near > 0  # without the hole some start there (so the test can fail)
