"""Does pfsm's placement need ARGoS's placeholder exclusion? The effect on the start and on the score.

Usage: python benchmarks/analyses/placeholder_exclusion.py [--runs 300] [--workers 2]

ARGoS's MoveRobots places the robots one by one and redraws a position that collides with a robot
still at its placeholder; with demiurge's placeholders (robot 1 at (0, -0.4), the rest stacked at
(0.4, -0.6)) robots 1..19 cannot start within 0.07 m of (0.4, -0.6). pfsm's placement has no such
hole. This benchmark places the robots both ways (`excluded` adds the hole, drawing as ARGoS does)
on the same seeds and compares: the share of draws the hole rejects, how far the start moves, and
the mean score of reference FSMs in several missions (paired t over the seeds: a seed whose draws never
fall in the hole starts, and runs, the same). The result is
recorded in benchmarks/results/placeholder_exclusion.txt; docs/missions.md states the decision.
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]  # the repository: this file is benchmarks/analyses/
sys.path.insert(0, str(ROOT))

from sim.engine import initial_poses as _PLAIN  # noqa: E402

HOLE = (0.4, -0.6)  # demiurge's stacked placeholders
CASES = (
    ("foraging", "FSM 455", "--nstates 5 --s0 4 --att0 4.47 --n0 3 --n0x0 2 --c0x0 1 --p0x0 0.37 --n0x1 0 --c0x1 1 "
     "--p0x1 0.83 --n0x2 0 --c0x2 0 --p0x2 0.6 --s1 0 --rwm1 10 --n1 3 --n1x0 3 --c1x0 1 --p1x0 0.75 --n1x1 0 "
     "--c1x1 2 --p1x1 0.34 --n1x2 1 --c1x2 3 --p1x2 8 --w1x2 18.5 --s2 5 --rep2 1.34 --n2 1 --n2x0 1 --c2x0 4 "
     "--p2x0 4 --w2x0 12.36 --s3 1 --n3 3 --n3x0 0 --c3x0 5 --p3x0 0.86 --n3x1 0 --c3x1 5 --p3x1 0.37 --n3x2 3 "
     "--c3x2 2 --p3x2 0.85 --s4 0 --rwm4 81 --n4 1 --n4x0 1 --c4x0 4 --p4x0 4 --w4x0 15.72"),
    ("aggregation", "explore, stop on black", "--nstates 2 --s0 0 --rwm0 50 --n0 1 --n0x0 0 --c0x0 0 --p0x0 1 --s1 1"),
    ("aac", "explore, stop on black", "--nstates 2 --s0 0 --rwm0 50 --n0 1 --n0x0 0 --c0x0 0 --p0x0 1 --s1 1"),
    ("spc", "anti-phototaxis, stop on black", "--nstates 2 --s0 3 --n0 1 --n0x0 0 --c0x0 0 --p0x0 1 --s1 1"),
)


def excluded_poses(rng, robots, walls, radius=None):
    """pfsm's placement with demiurge's placeholder hole: robots 1..19 also redraw near (0.4, -0.6)."""
    from sim import engine

    return _PLAIN(rng, robots, walls, engine.PLACEMENT_RADIUS if radius is None else radius, waiting=HOLE)


def _score(job: tuple[str, str, int, bool]) -> float:
    from sim import engine

    mission, fsm, seed, hole = job
    engine.initial_poses = excluded_poses if hole else _PLAIN
    return engine.simulate(fsm, mission, seed).score


def _rejected_share(draws: int = 200_000) -> float:
    """The share of placement draws in the disc that fall in the hole (before the other checks)."""
    rng = np.random.default_rng(1)
    a, b = rng.random(draws), rng.random(draws)
    a, b = np.minimum(a, b), np.maximum(a, b)
    x, y = b * 1.2 * np.cos(2 * np.pi * a / b), b * 1.2 * np.sin(2 * np.pi * a / b)
    return float(np.mean((x - HOLE[0]) ** 2 + (y - HOLE[1]) ** 2 < 0.07 ** 2))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=300)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    from scipy import stats

    from sim import sensors as S
    from sim.missions import get_mission
    from sim.runner import derive_seeds

    seeds = derive_seeds(77, args.runs)
    walls = S.WallSet.from_walls(get_mission("foraging").arena.walls)
    moved = sum(not np.array_equal(_PLAIN(np.random.default_rng(s), 20, walls)[0],
                                   excluded_poses(np.random.default_rng(s), 20, walls)[0]) for s in seeds[:200])
    lines = [f"# pfsm's placement with and without demiurge's placeholder hole ({args.runs} seeds, the same for "
             f"both; derive_seeds(77, {args.runs}))",
             f"share of placement draws in the hole: {_rejected_share():.4%}; seeds whose start changes at all: "
             f"{moved} of 200", "",
             f"{'mission':12s} {'FSM':32s} {'no hole':>10s} {'hole':>10s} {'diff':>9s} {'t':>6s}"]
    with ProcessPoolExecutor(args.workers) as pool:
        for mission, label, fsm in CASES:
            score = get_mission(mission).score
            plain = np.array([score(s) for s in pool.map(_score, [(mission, fsm, s, False) for s in seeds])])
            hole = np.array([score(s) for s in pool.map(_score, [(mission, fsm, s, True) for s in seeds])])
            t = stats.ttest_rel(hole, plain).statistic if np.any(hole != plain) else 0.0
            lines.append(f"{mission:12s} {label:32s} {plain.mean():10.4g} {hole.mean():10.4g} "
                         f"{hole.mean() - plain.mean():+9.3g} {t:+6.2f}")
            print(lines[-1], flush=True)
    text = "\n".join(lines) + "\n"
    (ROOT / "benchmarks" / "results" / "placeholder_exclusion.txt").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
