"""RM 1.2 behaviour modules and the AutoMoDe stepping rule, vectorised over robots.

automode-semantics.md sections 1.3 and 2. Everything the FSM fixes (behaviour of each state,
its vector coefficients, rwm, the condition table) is precomputed once per FSM in `Controller`.
Vectors are complex numbers in the robot frame (real part: ahead; imaginary part: left).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from sim._kernels import behave
from sim.fsm import FSM, Behaviour, condition_table, sample_transitions, target_table
from sim.sensors import MAX_SPEED

CArray = npt.NDArray[np.complex128]
FArray = npt.NDArray[np.float64]

FALLBACK_LENGTH = 0.1  # a direction vector shorter than this means "go straight"


def wheels_from_vector(d: CArray) -> FArray:
    """RM 1.2 wheel speeds (R, 2) in m/s for direction vectors d (R,) in the robot frame.

    Angle th of d in [0, 2 pi): (left, right) = (cos th, 1) if th in (0, pi), else (1, cos th),
    scaled to 12 cm/s; |d| < 0.1 counts as d = (1, 0), straight ahead.
    """
    length = np.abs(d)
    short = length < FALLBACK_LENGTH
    cos = np.where(short, 1.0, d.real / np.where(short, 1.0, length))
    left_half = (d.imag > 0.0) & ~short  # th in (0, pi)
    wheels = np.empty(d.shape + (2,))
    wheels[:, 0] = np.where(left_half, cos, 1.0)
    wheels[:, 1] = np.where(left_half, 1.0, cos)
    return wheels * MAX_SPEED


def _vector_coefficients(fsm: FSM) -> FArray:
    """Per state, the coefficients (of L, of V1, of P) of its direction vector d (S, 3).

    V1 is the RaB vector without alpha, so attraction's V(alpha) is alpha * V1 and repulsion's
    -alpha * V(alpha) is -alpha^2 * V1 (the quirk kept from AutoMoDe). alpha is truncated to an
    unsigned 8-bit integer first, as AutoMoDe stores it.
    """
    coefs = np.zeros((fsm.n_states, 3))
    for i, state in enumerate(fsm.states):
        b = state.behaviour
        if b is Behaviour.PHOTOTAXIS:
            coefs[i] = (1.0, 0.0, -5.0)
        elif b is Behaviour.ANTI_PHOTOTAXIS:
            coefs[i] = (-1.0, 0.0, -5.0)
        elif b is Behaviour.ATTRACTION:
            alpha = float(state.module[1])
            coefs[i] = (0.0, alpha, -6.0)
        elif b is Behaviour.REPULSION:
            alpha = float(state.module[1])
            coefs[i] = (0.0, -alpha * alpha, -5.0)
    return coefs


class Controller:
    """The PFSM of every robot: current state, entry flags, exploration sub-state; one `step` per tick.

    The behaviour modules run in the compiled kernel `sim._kernels.behave`; the stepping rule is
    `sim.fsm.sample_transitions` on the condition table of `sim.fsm.condition_table`, the same code
    the likelihood uses.
    """

    def __init__(self, fsm: FSM, robots: int) -> None:
        self.fsm = fsm
        self.robots = robots
        self.behaviour = np.array([int(s.behaviour) for s in fsm.states], dtype=np.int64)
        self.rwm = np.array([s.module[1] if s.behaviour is Behaviour.EXPLORATION else 1 for s in fsm.states],
                            dtype=np.int64)
        self.coefs = _vector_coefficients(fsm)
        self.cond = condition_table(fsm, max(robots - 1, 0))
        self.targets = target_table(fsm)
        self.has_transitions = bool((self.targets >= 0).any())
        self.state = np.zeros(robots, dtype=np.int64)
        self.entry = np.ones(robots, dtype=bool)
        # exploration sub-state: turning or walking, turning steps left, turn direction
        self.turning = np.zeros(robots, dtype=bool)
        self.turn_steps = np.zeros(robots, dtype=np.int64)
        self.turn_left = np.zeros(robots, dtype=bool)
        self.wheels = np.zeros((robots, 2))
        self.param_used = np.zeros(fsm.n_states, dtype=bool)  # per state: its parameter acted (sim.replay)
        self._turns = np.zeros((64 * robots, 4))  # every exploration turn (see `turns`), grown as needed
        self._n_turns = np.zeros(1, dtype=np.int64)
        self._turning_row = np.zeros(robots, dtype=np.int64)
        self._ended_row = np.full(robots, -1, dtype=np.int64)
        self._never_fired = np.full(robots, -1, dtype=np.int64)
        self._never_entry = np.zeros(robots, dtype=bool)

    @property
    def turns(self) -> FArray:
        """Every exploration turn so far (n, 4): state, its U(0, 1) draw, the turning ticks it lasted in that
        state, and how it ended: 0 cut short (the robot left the state, or the run ended, mid-turn), 1 it
        ended and the robot left the state at once (or the run ended), 2 it ended and the robot stayed."""
        return self._turns[:self._n_turns[0]].copy()

    def step(self, prox: FArray, light: FArray, rab_vec: FArray, neighbours: npt.NDArray[np.integer],
             ground: npt.NDArray[np.integer], u_turn: FArray, rng: np.random.Generator
             ) -> tuple[FArray, npt.NDArray[np.int64], npt.NDArray[np.bool_], npt.NDArray[np.int64],
                        npt.NDArray[np.int64]]:
        """One controller step (section 1.3) for all robots, from the raw (R, 8) proximity and light
        readings and the (R, 2) RaB vector (without alpha).

        Returns (wheels (R, 2) for the next tick, state, checked, fired, next_state).
        """
        state = self.state
        entry = self.entry
        behave(state, entry, self.behaviour, self.coefs, self.rwm, prox, light, rab_vec, self.turning,
               self.turn_steps, self.turn_left, u_turn, self.wheels, self.param_used, self._turning_row,
               self._ended_row, self._turns, self._n_turns)
        if self._n_turns[0] > len(self._turns) - self.robots:  # room for every robot to begin a turn next tick
            self._turns = np.concatenate([self._turns, np.zeros_like(self._turns)])
        checked = ~entry
        if self.has_transitions:
            # Draw for every robot (cheaper than selecting the checked ones) and discard the draws of
            # robots on their entry step: they check nothing.
            f, n = sample_transitions(self.cond, self.targets, state, neighbours, ground, rng)
            fired = np.where(entry, -1, f)
            nxt = np.where(entry, state, n)
            self.entry = nxt != state
        else:  # no transition anywhere: nothing to draw
            fired = self._never_fired
            nxt = state
            self.entry = self._never_entry
        self.state = nxt
        return self.wheels, state, checked, fired, nxt
