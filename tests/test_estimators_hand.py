"""Hand-computed values of every seed estimator (and PDIS, CWPDIS) on tiny traces.

The behaviour b has two stop states; each has one fixed-probability transition (beta 0.5) to the
other. The target pi lowers state 0's beta to 0.25. Exact likelihood ratios on checked steps:
stay in 0: 0.75/0.5 = 1.5; move 0 -> 1: 0.25/0.5 = 0.5; any step in state 1: 1.

Two runs x two robots x five steps (t = 0..4; t = 0 and the step after a move are entry steps):
    run 0, robot A: states 0 0 0 1 1  (t1 stay 1.5, t2 move 0.5, t3 entry, t4 stay 1)  rho = 0.75
    run 0, robot B: states 0 0 0 0 0  (four stays)                                      rho = 5.0625
    run 1, robot C: states 0 0 1 1 1  (t1 move 0.5, t2 entry, t3 and t4 stay 1)         rho = 0.5
    run 1, robot D: states 0 0 0 0 1  (t1, t2 stay, t3 move, t4 entry)                  rho = 1.125
Swarm rewards: run 0: r = 0 2 2 0 0 (score 4); run 1: r = 0 0 0 2 0 (score 2). N = 2, F_bar = 3.
"""

from __future__ import annotations

import numpy as np
import pytest

from estimators import estimate
from sim.fsm import Variant, parse_fsm, remove_state
from sim.trace import TraceSet

B = parse_fsm("--nstates 2 --s0 1 --n0 1 --n0x0 0 --c0x0 5 --p0x0 0.5 --s1 1 --n1 1 --n1x0 0 --c1x0 5 --p1x0 0.5")
PI = parse_fsm("--nstates 2 --s0 1 --n0 1 --n0x0 0 --c0x0 5 --p0x0 0.25 --s1 1 --n1 1 --n1x0 0 --c1x0 5 "
               "--p1x0 0.5")
STATES = [[[0, 0, 0, 1, 1], [0, 0, 0, 0, 0]], [[0, 0, 1, 1, 1], [0, 0, 0, 0, 1]]]
REWARD = [[0, 2, 2, 0, 0], [0, 0, 0, 2, 0]]


def tiny_traces(states=STATES, reward=REWARD) -> TraceSet:
    state = np.array(states, dtype=np.int8)
    nxt = np.concatenate([state[..., 1:], state[..., -1:]], axis=-1)  # the last step stays
    checked = np.ones(state.shape, bool)
    checked[..., 0] = False
    checked[..., 1:] = state[..., 1:] == state[..., :-1]
    fired = np.where(nxt != state, 0, -1).astype(np.int8)
    r = np.array(reward, dtype=np.float64)
    return TraceSet(fsm=str(B), mission="hand", state=state, next_state=nxt, checked=checked, fired=fired,
                    neighbours=np.zeros(state.shape, np.uint8), ground=np.ones(state.shape, np.uint8),
                    scores=r.sum(axis=1), objective=np.cumsum(r, axis=1), reward=r)


def value(name: str, target=PI, **options) -> float:
    return estimate(name, B, [target], tiny_traces(), **options)[0].value


def test_traces_are_consistent_with_the_example():
    tr = tiny_traces()
    assert tr.checked.sum() == 13
    assert tr.scores.tolist() == [4.0, 2.0]


def test_naive():
    assert value("naive") == pytest.approx(3.0)


def test_ois():
    # (1/E) sum_e sum_i rho G, G = F_e / N: (1/2) [(0.75 + 5.0625) * 2 + (0.5 + 1.125) * 1]
    assert value("ois") == pytest.approx(6.625)


def test_wis():
    # v_b(0) = mean(2/2 * 2, 2/2 * 1) = 1.5; v_b(1) = mean(1/2 * 2, 2/2 * 1) = 1; sum rho = 7.4375
    # WIS(0) = (0.75*2 + 5.0625*2 + 0.5*1 + 1.125*1) / 7.4375 = 13.25 / 7.4375
    # WIS(1) = (0.75*2 + 0.5*1 + 1.125*1) / 7.4375 = 3.125 / 7.4375
    # estimate = (1/2) * 3 * (WIS(0)/1.5 + WIS(1)/1) = 41/17
    assert value("wis") == pytest.approx(41 / 17)


def test_pwis():
    # P_WIS(0) = (0.75*3/5*2 + 5.0625*2 + 0.5*2/5*1 + 1.125*4/5*1) / 7.4375 = 12.125 / 7.4375
    # P_WIS(1) = (0.75*2/5*2 + 0.5*3/5*1 + 1.125*1/5*1) / 7.4375 = 1.125 / 7.4375
    # estimate = N * (P_WIS(0) + P_WIS(1)) = 2 * 13.25 / 7.4375
    assert value("pwis") == pytest.approx(2 * 13.25 / 7.4375)


def test_dwis_and_dois():
    # gamma = 0.5; records at t <= T-2 = 3 with r_t / N > 0.
    # run 0 (r/N = 0 1 1 0 0): records t=1 (g = 1 + 0.5*1 = 1.5) and t=2 (g = 1), robots A and B, state 0;
    #   future weights: A from t=1: 1.5*0.5*1 = 0.75, from t=2: 0.5; B: 1.5^3 = 3.375, 1.5^2 = 2.25.
    #   WIS_0(0) = (0.75*1.5 + 0.5*1 + 3.375*1.5 + 2.25*1) / 6.875 = 1.3; V_0(0) = 1.25
    # run 1 (r/N = 0 0 0 1 0): records t=3, g = 1: C in state 1 (weight 1), D in state 0 (weight 0.5).
    #   WIS_1(0) = 1, V_1(0) = 1, WIS_1(1) = 1, V_1(1) = 1
    # run averages: WIS(0) = 1.15, V(0) = 1.125, WIS(1) = 0.5, V(1) = 0.5
    # D_WIS = (1/2) * 3 * (1.15/1.125 + 1) = 91/30
    assert value("dwis", gamma=0.5) == pytest.approx(91 / 30)
    # window=2: each record weighted by its own and the next decision only (to t = 3 at most).
    #   run 0: A t=1 1.5*0.5 = 0.75, A t=2 0.5*1 = 0.5, B 2.25 and 2.25: WIS_0(0) = 7.25 / 5.75 = 29/23;
    #   run 1 unchanged. WIS(0) = (29/23 + 1) / 2 = 26/23: D_WIS = 1.5 * (26/23 / 1.125 + 1) = 415/138
    assert value("dwis", gamma=0.5, window=2) == pytest.approx(415 / 138)
    # window=3 reaches t = 3 from every record here (the windowed path, 3 < T-1): the full product again
    assert value("dwis", gamma=0.5, window=3) == pytest.approx(91 / 30)
    # rdwis: the ratios weighted by the states' records, 5 in state 0 (run 0: A, B at t=1, 2; run 1: D) and
    #   1 in state 1 (C): (1/2) * 3 * 2 * (5/6 * 1.15/1.125 + 1/6 * 1) = 55/18
    assert value("rdwis", gamma=0.5) == pytest.approx(55 / 18)
    # D_OIS: WIS_0(0) = 8.9375 / 4, WIS_1(0) = 0.5 / 1, WIS_1(1) = 1 / 1
    #   WIS(0) = (2.234375 + 0.5) / 2 = 1.3671875, WIS(1) = 0.5
    assert value("dois", gamma=0.5) == pytest.approx(1.5 * (1.3671875 / 1.125 + 1.0))


def test_dwis_time_strata():
    # strata=2 over t in [0, T-1) = [0, 4): bins t // 2, so {0, 1} and {2, 3}. gamma = 0.5, weights as above.
    # run 0, state 0: bin 0 holds A t=1 (0.75, g 1.5) and B t=1 (3.375, 1.5): 1.5; bin 1 holds A t=2 (0.5, 1) and
    #   B t=2 (2.25, 1): 1. Two records each: WIS_0(0) = (2 * 1.5 + 2 * 1) / 4 = 1.25 = V_0(0).
    # run 1: one record per state (t=3), unchanged. So WIS(0) = V(0), WIS(1) = V(1): D_WIS = F_bar = 3.
    # Here the return depends on the step alone, and plain D_WIS's 91/30 is the weights moving state 0's mean
    # toward the earlier, larger returns (B's weights grow with its remaining stays): what the strata remove.
    assert value("dwis", gamma=0.5, strata=2) == pytest.approx(3.0)
    assert value("dwis", gamma=0.5, strata=1) == pytest.approx(91 / 30)  # one bin: D_WIS itself
    assert value("dwis", gamma=0.5, strata=4) == pytest.approx(3.0)  # a bin per step


def test_dwis_with_impossible_decisions():
    # pi0 never leaves state 0 (beta 0): stay 1/0.5 = 2, move 0 -> 1 impossible; state 1 unchanged. gamma = 0.5.
    # drop (the reference): A's records (t=1, 2) meet A's move at t=2: weight 0; B: 2^3 = 8 and 2^2 = 4.
    #   WIS_0(0) = (8*1.5 + 4*1) / 12 = 4/3; run 1: C (state 1) weight 1, D (state 0) moves at t=3: weight 0,
    #   so WIS_1(0) = 0. WIS(0) = 2/3, WIS(1) = 0.5: D_WIS = 1.5 * (2/3 / 1.125 + 1) = 43/18
    # lower: A t=1 keeps the decision before the move (weight 2) and the reward before it (g1 - 0.5 g2 = 1);
    #   A t=2 weight 1, value 0; B unchanged: WIS_0(0) = (2*1 + 0 + 8*1.5 + 4*1) / 15 = 1.2; D t=3 weight 1,
    #   value 0: WIS_1(0) = 0. WIS(0) = 0.6: D_WIS = 1.5 * (0.6 / 1.125 + 1) = 2.3
    pi0 = parse_fsm("--nstates 2 --s0 1 --n0 1 --n0x0 0 --c0x0 5 --p0x0 0 --s1 1 --n1 1 --n1x0 0 --c1x0 5 "
                    "--p1x0 0.5")
    assert value("dwis", target=pi0, gamma=0.5) == pytest.approx(43 / 18)
    assert value("dwis", target=pi0, gamma=0.5, impossible="lower") == pytest.approx(2.3)
    # without impossible decisions, lower is the reference
    assert value("dwis", gamma=0.5, impossible="lower") == pytest.approx(91 / 30)
    assert value("dwis", gamma=0.5, window=2, impossible="lower") == pytest.approx(415 / 138)


def test_ire_state_removal():
    # gamma = 0.5, remove state 1. Credits from the rewarded step back through its segment:
    # run 0: rewarded t=1, t=2 -> credits t0 .5, t1 1, t2 1 (all state 0, both robots);
    #   ref_0(0) = 5 / 8 visits = 0.625, ref_0(1) = 0 / 2 = 0
    # run 1: rewarded t=3 -> credits t0 .125, t1 .25, t2 .5, t3 1;
    #   C (0 0 1 1 1): state 0 gets .375, state 1 gets 1.5; D (0 0 0 0 1): state 0 gets 1.875
    #   ref_1(0) = 2.25 / 6 = 0.375, ref_1(1) = 1.5 / 4 = 0.375
    #   with state 1 removed, C's segment holds state 1: est_1(0) = 1.875 / 6, est_1(1) = 0
    # ref = (0.5, 0.1875), est = (0.46875, 0); w = visits (14, 6) / 20
    # IRE = 0.7 * 3 * 0.46875 / 0.5 + 0.3 * 3 * 0 = 1.96875; with pi = b: 0.7 * 3 + 0.3 * 3 = 3
    assert value("ire", remove_state(B, 1), gamma=0.5) == pytest.approx(1.96875)
    assert value("ire", B, gamma=0.5) == pytest.approx(3.0)
    assert value("ire", PI, gamma=0.5) == pytest.approx(3.0)  # nothing removed: the reference value


def test_removal_weights_in_ois():
    # remove state 1: the target's state 0 has no transition, so P_pi(stay) = 1 and stays weigh 1/0.5 = 2;
    # entering the removed state has P_pi = 0. Only robot B (four stays, run 0) keeps weight 16.
    assert value("ois", remove_state(B, 1)) == pytest.approx(0.5 * 16 * 2)
    assert value("pwis", remove_state(B, 1)) == pytest.approx(2 * 2.0)


def test_pdis_and_cwpdis():
    # per-decision weights w_{0:t}; prediction N * (1/n) sum_i sum_t w r_t / N
    # run 0: 2 * (1.5 + 0.75) + 2 * (1.5 + 2.25) = 12; run 1: 2 * (0.5 + 1.125) = 3.25; / (E N) = 4
    assert value("pdis") == pytest.approx(15.25 / 4)
    # CWPDIS = N sum_t sum_i w r / sum_i w over all 4 episodes:
    # t=1: 3 / 5; t=2: 3 / 5.75; t=3: 1.625 / 5.75  ->  2 * 323/230
    assert value("cwpdis") == pytest.approx(323 / 115)
    # window 1: w = rho_t: run 0: 2*(1.5 + 0.5) + 2*(1.5 + 1.5) = 10; run 1: 2*(1 + 0.5) = 3
    assert value("pdis", window=1) == pytest.approx(13 / 4)


def test_seed_likelihood_model():
    # seed model: P(stay) = 1/k = 1 in both, P(move) = beta: ratios stay 1, move 0.5
    # rho: A 0.5, B 1, C 0.5, D 0.5 -> OIS = (1/2) [(0.5 + 1) * 2 + (0.5 + 0.5) * 1] = 2
    assert value("ois", likelihood="seed") == pytest.approx(2.0)


def test_variant_with_identity_map_equals_plain_target():
    tr = tiny_traces()
    plain = estimate("dwis", B, [PI], tr, gamma=0.5)[0].value
    variant = estimate("dwis", B, [Variant.same_states(PI, "pi")], tr, gamma=0.5)[0]
    assert variant.value == pytest.approx(plain)
    assert variant.target == "pi"
