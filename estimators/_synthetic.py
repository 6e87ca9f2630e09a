"""A synthetic environment with a known answer, for testing and benchmarking the estimators.

Robots run an FSM with AutoMoDe's stepping rule (`sim.fsm.sample_transitions`) while their sensor
values evolve by a random process that depends only on the behaviour module of the current state:
the ground class is a Markov chain, the neighbour count a binomial draw, and each robot earns a
unit reward with a probability depending on (behaviour, ground). Nothing in the environment
depends on the transition parameters, so importance sampling over the controller's decisions is
exact here: the true mean score of any target is what simulating it gives.

`lag=0` (default): the sensors and reward of step t follow the module of the state current at t.
`lag=1`: they follow the module of the state at t-1, as in the simulator and in ARGoS (the wheel
command chosen at t-1 moves the robot before step t's sensing); step 0 follows `start_behaviour`.
With lag=1, (ground, neighbours) is exactly the Markov chain driven by the executed module that
the model-based estimators assume.

`fresh` > 0: a module that has run for fewer than `fresh` steps since its state was entered earns
`fresh_reward[behaviour]` more reward probability, as AutoMoDe's exploration resets its turn on entry:
the world then depends on the time since entry, which (ground, neighbours) does not hold and the
model's `entry_age` classes do.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from sim.fsm import FSM, condition_table, emit_fsm, sample_transitions, target_table
from sim.trace import TraceSet


def _default_ground() -> npt.NDArray[np.float64]:
    # rows: behaviour 0..5; each a 3x3 ground-class Markov matrix (from class, to class)
    sticky = np.array([[0.90, 0.10, 0.00], [0.05, 0.90, 0.05], [0.00, 0.10, 0.90]])
    mixing = np.array([[0.60, 0.30, 0.10], [0.20, 0.60, 0.20], [0.10, 0.30, 0.60]])
    still = np.eye(3)
    return np.stack([mixing, still, sticky, sticky, mixing, mixing])


@dataclass(frozen=True)
class SyntheticEnv:
    """Sensor and reward processes of the synthetic world, indexed by behaviour code (0..5)."""

    max_neighbours: int = 8
    neighbour_rate: tuple[float, ...] = (0.2, 0.5, 0.3, 0.1, 0.7, 0.05)  # binomial p per behaviour
    ground: npt.NDArray[np.float64] = field(default_factory=_default_ground)  # (6, 3, 3)
    reward: npt.NDArray[np.float64] = field(default_factory=lambda: np.array(
        [[0.05, 0.01, 0.02], [0.0, 0.0, 0.0], [0.02, 0.01, 0.10], [0.10, 0.01, 0.0],
         [0.03, 0.02, 0.03], [0.01, 0.0, 0.01]]))  # (6, 3): P(reward 1 | behaviour, ground)
    lag: int = 0  # 1: step t's sensors and reward follow the module run at t-1 (physical timing)
    start_behaviour: int = 1  # with lag=1, the module behind step 0 (nothing has run yet: stop)
    fresh: int = 0  # steps after a state's entry during which its module earns fresh_reward more
    fresh_reward: tuple[float, ...] = (0.0,) * 6  # per behaviour


def simulate_synthetic(fsm: FSM, *, runs: int, robots: int, steps: int, seed: int | np.random.Generator = 0,
                       env: SyntheticEnv | None = None) -> TraceSet:
    """Run `fsm` in the synthetic world; the TraceSet carries rewards, objective and per-robot credit.

    Vectorised over all runs x robots; one Python iteration per step.
    """
    env = env or SyntheticEnv()
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    R = runs * robots
    cond, targets = condition_table(fsm, env.max_neighbours), target_table(fsm)
    codes = np.array([int(s.behaviour) for s in fsm.states])
    rate = np.asarray(env.neighbour_rate)
    cum_ground = np.cumsum(env.ground, axis=-1)
    shape = (R, steps)
    state = np.zeros(shape, np.int8)
    next_state = np.zeros(shape, np.int8)
    checked = np.zeros(shape, bool)
    fired = np.full(shape, -1, np.int8)
    neighbours = np.zeros(shape, np.uint8)
    ground = np.zeros(shape, np.uint8)
    credit = np.zeros(shape)
    s = np.zeros(R, np.int64)
    g = np.ones(R, np.int64)  # gray before the first step
    entry = np.ones(R, bool)
    previous = np.full(R, -1, np.int64)  # the state at t-1 (-1 before the start)
    age = np.zeros(R, np.int64)  # steps since the current state was entered
    previous_age = np.full(R, steps, np.int64)
    fresh_reward = np.asarray(env.fresh_reward, dtype=np.float64)
    for t in range(steps):
        if env.lag == 0:
            beh, driver_age = codes[s], age
        else:
            beh = np.where(previous >= 0, codes[np.maximum(previous, 0)], env.start_behaviour)
            driver_age = previous_age
        g = (rng.random(R)[:, None] < cum_ground[beh, g]).argmax(axis=1)
        n = rng.binomial(env.max_neighbours, rate[beh])
        p_reward = env.reward[beh, g] + np.where(driver_age < env.fresh, fresh_reward[beh], 0.0)
        credit[:, t] = rng.random(R) < p_reward
        f, nxt = sample_transitions(cond, targets, s, n, g, rng)
        f = np.where(entry, -1, f)
        nxt = np.where(entry, s, nxt)
        state[:, t], next_state[:, t], checked[:, t], fired[:, t] = s, nxt, ~entry, f
        neighbours[:, t], ground[:, t] = n, g
        entry = nxt != s
        previous, previous_age = s, age
        age = np.where(entry, 0, age + 1)
        s = nxt

    def stack(a: np.ndarray) -> np.ndarray:
        return a.reshape(runs, robots, steps)

    credit3 = stack(credit)
    reward = credit3.sum(axis=1)
    objective = np.cumsum(reward, axis=1)
    return TraceSet(fsm=emit_fsm(fsm), mission="synthetic", state=stack(state), next_state=stack(next_state),
                    checked=stack(checked), fired=stack(fired), neighbours=stack(neighbours),
                    ground=stack(ground), scores=objective[:, -1].copy(), objective=objective, reward=reward,
                    credit=credit3, meta={"env": "estimators._synthetic"})


def true_mean_score(fsm: FSM, *, robots: int, steps: int, runs: int = 2000, seed: int = 12345,
                    env: SyntheticEnv | None = None) -> tuple[float, float]:
    """(mean score, its standard error) of `fsm` in the synthetic world, by plain simulation."""
    scores = simulate_synthetic(fsm, runs=runs, robots=robots, steps=steps, seed=seed, env=env).scores
    return float(scores.mean()), float(scores.std(ddof=1) / np.sqrt(runs))
