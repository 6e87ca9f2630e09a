"""The estimator interface, target == behaviour identities, edge cases, bootstrap and log-space stability."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from test_estimators_hand import PI, B, tiny_traces

from estimators import EstimatorError, Neighbourhood, Prediction, _core, estimate, list_estimators, rank
from estimators._core import get_estimator
from estimators._synthetic import simulate_synthetic
from sim.errors import PfsmError
from sim.fsm import FSM, Variant, parse_fsm, remove_state
from sim.trace import TraceSet

ALL = [d["name"] for d in list_estimators()]
NEEDS_REWARDS = {d["name"] for d in list_estimators() if d["needs_rewards"]}

# Three states, all reachable: exploration -> stop on black floor or by chance, stop -> phototaxis on
# neighbours, phototaxis -> exploration by chance or on white floor.
THREE = parse_fsm("--nstates 3 --s0 0 --rwm0 5 --n0 2 --n0x0 0 --c0x0 0 --p0x0 0.6 --n0x1 0 --c0x1 5 "
                  "--p0x1 0.1 --s1 1 --n1 1 --n1x0 1 --c1x0 3 --p1x0 3 --w1x0 2.5 --s2 2 --n2 2 --n2x0 0 "
                  "--c2x0 5 --p2x0 0.2 --n2x1 0 --c2x1 2 --p2x1 0.5")


def with_p(fsm: FSM, state: int, transition: int, p: float) -> FSM:
    st = fsm.states[state]
    trs = list(st.transitions)
    trs[transition] = dataclasses.replace(trs[transition], p=p)
    states = list(fsm.states)
    states[state] = dataclasses.replace(st, transitions=tuple(trs))
    return FSM(tuple(states), fsm.id)


@pytest.fixture(scope="module")
def synth() -> TraceSet:
    return simulate_synthetic(THREE, runs=6, robots=4, steps=200, seed=3)


def subset_runs(traces: TraceSet, runs: list[int] | np.ndarray) -> TraceSet:
    """The TraceSet made of the given runs (repeats allowed)."""
    arrays = {f.name: getattr(traces, f.name)[runs] for f in dataclasses.fields(traces)
              if isinstance(getattr(traces, f.name), np.ndarray)}
    return dataclasses.replace(traces, **arrays)


# ---------------------------------------------------------------------------------------------
# Interface


def test_registry_describes_every_estimator():
    names = {d["name"] for d in list_estimators()}
    assert {"naive", "wis", "pwis", "ois", "dwis", "dois", "ire", "pdis", "cwpdis", "dawis"} <= names
    for d in list_estimators():
        assert d["description"] and isinstance(d["options"], dict)
        assert d["common_options"]["likelihood"] == "automode"
    options = {d["name"]: d["options"] for d in list_estimators()}
    assert options["dwis"] == {"gamma": 0.99, "window": None, "impossible": "drop", "strata": None}
    assert options["dois"] == {"gamma": 0.99}
    assert options["ire"] == {"gamma": 0.98} and options["pdis"] == {"window": None}


def test_estimators_run_blas_on_one_thread_and_give_the_threads_back(synth, monkeypatch):
    from threadpoolctl import threadpool_info

    def blas_threads() -> list[int]:
        return [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]

    seen = []
    info = get_estimator("naive")
    spy = dataclasses.replace(info, func=lambda nb, opts: seen.append(blas_threads()) or info.func(nb, opts))
    monkeypatch.setitem(_core._REGISTRY, "naive", spy)
    before = blas_threads()
    estimate("naive", THREE, [THREE], synth)
    assert seen == [[1] * len(before)] and blas_threads() == before


def test_one_prediction_per_target_in_order(synth):
    targets = [THREE, with_p(THREE, 0, 1, 0.3), remove_state(THREE, 2)]
    for name in ALL:
        preds = estimate(name, THREE, targets, synth)
        assert len(preds) == 3 and all(isinstance(p, Prediction) for p in preds)
        assert all(np.isfinite(p.value) for p in preds)
        assert preds[2].target == "remove state 2"
        with pytest.raises(dataclasses.FrozenInstanceError):
            preds[0].value = 1.0  # type: ignore[misc]
    assert estimate("naive", THREE, [], synth) == []


def test_ess_for_weighted_estimators_only(synth):
    for name in ALL:
        pred = estimate(name, THREE, [THREE], synth)[0]
        if name in ("naive", "ire", "model"):  # no importance weights
            assert pred.ess is None
        else:
            assert pred.ess is not None and pred.ess > 0


def test_behaviour_none_uses_the_traces_fsm(synth):
    a = estimate("dwis", None, [THREE], synth)[0].value
    assert a == pytest.approx(estimate("dwis", THREE, [THREE], synth)[0].value)


def test_rank_orders_by_prediction(synth):
    targets = [with_p(THREE, 0, 1, p) for p in (0.05, 0.1, 0.3)]
    order = rank("cwpdis", THREE, targets, synth)
    values = [p.value for p in estimate("cwpdis", THREE, targets, synth)]
    assert [values[k] for k in order] == sorted(values, reverse=True)


@pytest.mark.parametrize("options, match", [
    ({"gama": 0.9}, "no option 'gama'"),
    ({"gamma": 1.5}, "gamma"),
    ({"gamma": 0}, "gamma"),
    ({"likelihood": "exact"}, "likelihood"),
    ({"reward": "robot"}, "reward"),
    ({"n_boot": 0}, "n_boot"),
    ({"level": 1.0}, "level"),
    ({"ci": "yes"}, "ci"),
    ({"seed": -1}, "seed"),
])
def test_bad_options_raise_a_precise_error(synth, options, match):
    with pytest.raises(EstimatorError, match=match):
        estimate("dwis", THREE, [THREE], synth, **options)


def test_bad_window_and_states(synth):
    with pytest.raises(EstimatorError, match="window"):
        estimate("pdis", THREE, [THREE], synth, window=0)
    with pytest.raises(EstimatorError, match="no option 'window'"):
        estimate("dois", THREE, [THREE], synth, window=5)
    with pytest.raises(EstimatorError, match="impossible='skip': expected 'drop' or 'lower'"):
        estimate("dwis", THREE, [THREE], synth, impossible="skip")
    with pytest.raises(EstimatorError, match="strata=0: expected None or an integer >= 1"):
        estimate("dwis", THREE, [THREE], synth, strata=0)
    with pytest.raises(EstimatorError, match="no option 'strata'"):
        estimate("dois", THREE, [THREE], synth, strata=4)
    with pytest.raises(EstimatorError, match="states"):
        estimate("wis", THREE, [THREE], synth, states="some")


def test_unknown_estimator():
    with pytest.raises(EstimatorError, match="unknown estimator 'dwiss'.*dwis"):
        estimate("dwiss", B, [PI], tiny_traces())
    assert issubclass(EstimatorError, PfsmError)


def test_target_state_count_must_match_or_come_with_a_map():
    two = tiny_traces()
    one = remove_state(B, 1).fsm
    with pytest.raises(EstimatorError, match="Variant"):
        estimate("ois", B, [one], two)
    with pytest.raises(EstimatorError, match="state map"):
        estimate("ois", B, [Variant(one, (0,))], two)
    with pytest.raises(EstimatorError, match="outside"):
        estimate("ois", B, [Variant(one, (0, 1))], two)
    with pytest.raises(EstimatorError, match="two states onto one"):
        estimate("ois", B, [Variant(B, (0, 0))], two)
    with pytest.raises(EstimatorError, match="expected an FSM or a Variant"):
        estimate("ois", B, ["--nstates 1"], two)  # type: ignore[list-item]


def test_traces_of_another_fsm_are_refused(synth):
    with pytest.raises(EstimatorError, match="another FSM"):
        estimate("ois", B, [B], synth)


def test_missing_rewards_only_stop_the_estimators_that_need_them():
    tr = dataclasses.replace(tiny_traces(), reward=None, objective=None)
    for name in ALL:
        if name in NEEDS_REWARDS:
            with pytest.raises(EstimatorError, match="per-step rewards"):
                estimate(name, B, [PI], tr)
        else:
            assert np.isfinite(estimate(name, B, [PI], tr)[0].value)
    with pytest.raises(EstimatorError, match="credit"):
        estimate("ois", B, [PI], tr, reward="credit")


def test_step_impossible_under_the_behaviour_is_reported():
    certain = parse_fsm("--nstates 2 --s0 1 --n0 1 --n0x0 0 --c0x0 5 --p0x0 1 --s1 1 --n1 1 --n1x0 0 "
                        "--c1x0 5 --p1x0 0.5")
    tr = dataclasses.replace(tiny_traces(), fsm=str(certain))  # robot B stays in 0, impossible if beta = 1
    with pytest.raises(EstimatorError, match="probability 0 under the behaviour"):
        estimate("ois", certain, [certain], tr)


def test_inconsistent_traces_are_reported():
    tr = tiny_traces()
    bad = tr.next_state.copy()
    bad[0, 1, 2] = 1  # robot B: a checked move at t=2, but state[3] is still 0
    with pytest.raises(EstimatorError, match="state\\[3\\] != next_state\\[2\\]"):
        estimate("ois", B, [PI], dataclasses.replace(tr, next_state=bad))


# ---------------------------------------------------------------------------------------------
# Target == behaviour


IDENTITY_EQUALS_NAIVE = ["pwis", "ois", "dwis", "dois", "pdis", "cwpdis", "dawis"]


@pytest.mark.parametrize("name", IDENTITY_EQUALS_NAIVE)
@pytest.mark.parametrize("likelihood", ["automode", "seed"])
def test_identity_target_gives_the_naive_value(synth, name, likelihood):
    naive = synth.mean_score
    pred = estimate(name, THREE, [THREE], synth, likelihood=likelihood)[0]
    assert pred.value == pytest.approx(naive, rel=1e-9)


def test_identity_for_windowed_and_credit_variants(synth):
    naive = synth.mean_score
    for name in ("pdis", "cwpdis", "dwis"):
        assert estimate(name, THREE, [THREE], synth, window=7)[0].value == pytest.approx(naive)
    assert estimate("dwis", THREE, [THREE], synth, strata=10)[0].value == pytest.approx(naive)
    for name in ("ois", "pwis", "pdis", "cwpdis", "dwis"):
        assert estimate(name, THREE, [THREE], synth, reward="credit")[0].value == pytest.approx(naive)


def test_wis_identity_depends_on_visited_states(synth):
    # all three states are visited here, so WIS(s) = v_b(s) for each and the estimate is F_bar
    assert estimate("wis", THREE, [THREE], synth)[0].value == pytest.approx(synth.mean_score)
    # with a never-visited state, the literal (1/|S|) over all states gives F_bar * visited / |S|
    four = FSM(THREE.states + (THREE.states[1],))  # state 3: no transition leads to it
    tr = dataclasses.replace(synth, fsm=str(four))
    assert estimate("wis", four, [four], tr)[0].value == pytest.approx(synth.mean_score * 3 / 4)
    assert estimate("wis", four, [four], tr, states="visited")[0].value == pytest.approx(synth.mean_score)
    assert estimate("dwis", four, [four], tr)[0].value == pytest.approx(synth.mean_score)  # ratio 1 if V_b = 0


def test_ire_identity_is_naive_only_when_every_visited_state_earns_credit(synth):
    assert estimate("ire", THREE, [THREE], synth)[0].value == pytest.approx(synth.mean_score)
    # the hand example with a reward only before state 1 is ever visited: state 1 has ref = 0
    tr = tiny_traces(reward=[[0, 2, 2, 0, 0], [0, 2, 0, 0, 0]])
    value = estimate("ire", B, [B], tr, gamma=0.5)[0].value
    assert value < tr.mean_score


def test_ire_ignores_parameter_changes(synth):
    target = with_p(THREE, 0, 1, 0.4)
    a, b = estimate("ire", THREE, [THREE, target], synth)
    assert a.value == pytest.approx(b.value)


# ---------------------------------------------------------------------------------------------
# Edge cases


def test_initial_state_removed_gives_zero_weights(synth):
    target = remove_state(THREE, 0)
    for name in ("wis", "pwis", "ois", "pdis", "cwpdis"):
        pred = estimate(name, THREE, [target], synth)[0]
        assert pred.value == 0.0 and pred.ess == 0.0
    for name in ("dwis", "dois", "dawis", "ire"):
        assert np.isfinite(estimate(name, THREE, [target], synth)[0].value)


def test_removed_state_zeroes_episodes_that_enter_it():
    tr = tiny_traces()
    nb = Neighbourhood(B, [remove_state(B, 1)], tr)
    lw = nb.episode_log_weight(0, "automode")
    assert np.isneginf(lw[0, 0]) and np.isneginf(lw[1, 0]) and np.isneginf(lw[1, 1])
    assert lw[0, 1] == pytest.approx(4 * np.log(2.0))


def test_probabilities_exactly_zero_and_one():
    tr = tiny_traces()
    never = with_p(B, 0, 0, 0.0)  # state 0 never leaves: like removing state 1 for these traces
    assert estimate("ois", B, [never], tr)[0].value == pytest.approx(16.0)
    assert estimate("ois", B, [remove_state(B, 1)], tr)[0].value == pytest.approx(16.0)
    always = with_p(B, 0, 0, 1.0)  # state 0 always leaves: stays weigh 0, the move weighs 2
    # only robot C (t1 move, then state 1) keeps weight 2: OIS = (1/2) (2 * 1)
    assert estimate("ois", B, [always], tr)[0].value == pytest.approx(1.0)
    for name in ALL:
        for target in (never, always):
            assert np.isfinite(estimate(name, B, [target], tr)[0].value)


def test_zero_weight_sums_follow_the_rules():
    tr = tiny_traces()
    target = with_p(with_p(B, 0, 0, 1.0), 1, 0, 1.0)  # every robot stays once somewhere: impossible
    (pred,) = estimate("wis", B, [target], tr)
    assert pred.value == 0.0 and pred.ess == 0.0
    assert estimate("cwpdis", B, [target], tr)[0].value == 0.0


def test_state_never_visited_keeps_every_estimator_finite(synth):
    four = FSM(THREE.states + (THREE.states[1],))
    tr = dataclasses.replace(synth, fsm=str(four))
    targets = [four, Variant(THREE, (0, 1, 2, None), "drop the unvisited state")]
    for name in ALL:
        assert all(np.isfinite(p.value) for p in estimate(name, four, targets, tr))


def test_no_positive_reward_at_all():
    tr = tiny_traces(reward=[[0, 0, 0, 0, 0], [0, 0, 0, 0, 0]])
    for name in ALL:
        assert estimate(name, B, [PI], tr)[0].value == 0.0


# ---------------------------------------------------------------------------------------------
# Bootstrap over whole runs


@pytest.mark.parametrize("name", ALL)
def test_run_counts_equal_repeating_runs(synth, name):
    """combine(counts) must be the estimator on the TraceSet with runs repeated: the bootstrap's basis."""
    targets = [with_p(THREE, 0, 1, 0.25), remove_state(THREE, 1)]
    picks = np.array([0, 0, 2, 3, 3, 3, 5])
    counts = np.bincount(picks, minlength=synth.runs).astype(np.float64)[None, :]
    info = get_estimator(name)
    opts = {**{"likelihood": "automode", "reward": "swarm"}, **info.options}
    stats = info.func(Neighbourhood(THREE, targets, synth), opts)
    direct = estimate(name, THREE, targets, subset_runs(synth, picks))
    for st, pred in zip(stats, direct, strict=True):
        assert st.combine(counts)[0] == pytest.approx(pred.value, rel=1e-9, abs=1e-12)


def test_bootstrap_interval_is_seeded(synth):
    target = with_p(THREE, 0, 1, 0.25)
    a = estimate("dwis", THREE, [target], synth, ci=True, n_boot=50, seed=1)[0]
    b = estimate("dwis", THREE, [target], synth, ci=True, n_boot=50, seed=1)[0]
    c = estimate("dwis", THREE, [target], synth, ci=True, n_boot=50, seed=2)[0]
    assert a.interval == b.interval and a.interval != c.interval
    lo, hi = a.interval
    assert lo <= hi
    naive = estimate("naive", THREE, [target], synth, ci=True)[0]
    assert synth.scores.min() <= naive.interval[0] <= naive.value <= naive.interval[1] <= synth.scores.max()
    assert estimate("dwis", THREE, [target], synth)[0].interval is None


# ---------------------------------------------------------------------------------------------
# Log space: 2500-step products


def test_huge_weights_neither_overflow_nor_underflow():
    # behaviour: stay with probability 0.1; target: stay with 0.9 -> each stay weighs 9, 2499 stays
    # give 9^2499 ~ e^5490. Robot 2 moves at its last step (weight 1/9): its log weight is 2 log 9 less.
    b = parse_fsm("--nstates 2 --s0 1 --n0 1 --n0x0 0 --c0x0 5 --p0x0 0.9 --s1 1 --n1 1 --n1x0 0 --c1x0 5 "
                  "--p1x0 0.5")
    pi = with_p(b, 0, 0, 0.1)
    T = 2500
    state = np.zeros((1, 2, T), np.int8)
    nxt = state.copy()
    nxt[0, 1, -1] = 1
    checked = np.ones_like(state, bool)
    checked[..., 0] = False
    credit = np.zeros((1, 2, T))
    credit[0, 0, 10] = 1.0  # only robot 1 earns
    tr = TraceSet(fsm=str(b), mission="x", state=state, next_state=nxt, checked=checked,
                  fired=np.where(nxt != state, 0, -1).astype(np.int8), neighbours=np.zeros_like(state, np.uint8),
                  ground=np.ones_like(state, np.uint8), scores=np.array([1.0]), reward=credit.sum(axis=1),
                  objective=np.cumsum(credit.sum(axis=1), axis=1), credit=credit)
    c = 1 / 81
    pwis = estimate("pwis", b, [pi], tr, reward="credit")[0]
    assert pwis.value == pytest.approx(2 * 1 / (1 + c))
    assert pwis.ess == pytest.approx((1 + c) ** 2 / (1 + c * c))
    for name in ALL:
        for reward in ("swarm", "credit"):
            value = estimate(name, b, [pi], tr, reward=reward)[0].value
            assert not np.isnan(value)
            if name not in ("ois", "pdis", "dois", "dr"):  # ordinary IS: e^5490 is honestly infinite
                assert np.isfinite(value)
    # per-decision weights at the reward step are moderate: w_{0:10} = 9^10 for both robots
    assert estimate("cwpdis", b, [pi], tr, reward="credit")[0].value == pytest.approx(2 * 0.5)
    assert estimate("pdis", b, [pi], tr, reward="credit")[0].value == pytest.approx(9.0**10)


# ---------------------------------------------------------------------------------------------
# Discounting-aware WIS against Sutton & Barto's sums written out


def _dawis_reference(b: FSM, pi: FSM, tr: TraceSet, gamma: float) -> float:
    nb = Neighbourhood(b, [pi], tr)
    rho = np.exp(nb.log_ratio(0, "automode"))
    r = np.maximum(0.0, tr.reward / tr.robots)
    E, N, T = tr.state.shape
    S = b.n_states
    num, den = np.zeros((E, S)), np.zeros((E, S))
    gsum, count = np.zeros((E, S)), np.zeros((E, S))
    for e in range(E):
        for i in range(N):
            for t in range(T):
                if r[e, t] <= 0:
                    continue
                # eq. 5.9/5.10 numerator and denominator terms, flat partial returns G_{t:h} = sum_{u<h} r_u
                m_t = d_t = 0.0
                for h in range(t + 1, T):
                    w = np.prod(rho[e, i, t:h])
                    m_t += (1 - gamma) * gamma ** (h - t - 1) * w * r[e, t:h].sum()
                    d_t += (1 - gamma) * gamma ** (h - t - 1) * w
                w = np.prod(rho[e, i, t:T])
                m_t += gamma ** (T - t - 1) * w * r[e, t:T].sum()
                d_t += gamma ** (T - t - 1) * w
                s = tr.state[e, i, t]
                num[e, s] += m_t
                den[e, s] += d_t
                gsum[e, s] += sum(gamma ** (u - t) * r[e, u] for u in range(t, T))
                count[e, s] += 1
    wis_es = np.divide(num, den, out=np.zeros_like(num), where=den > 0)
    V = np.divide(gsum, count, out=np.zeros_like(gsum), where=count > 0)
    wis_s, v_s = wis_es.mean(axis=0), V.mean(axis=0)
    ratio = np.where(v_s != 0, np.divide(wis_s, v_s, out=np.ones_like(v_s), where=v_s != 0), 1.0)
    return float(tr.scores.mean() * ratio.mean())


@pytest.mark.parametrize("gamma", [0.5, 0.9, 1.0])
def test_dawis_matches_the_definition(gamma):
    tr = tiny_traces(reward=[[0, 2, 2, 0, 1], [1, 0, 0, 2, 3]])
    for target in (PI, with_p(B, 1, 0, 0.8)):
        expected = _dawis_reference(B, target, tr, gamma)
        assert estimate("dawis", B, [target], tr, gamma=gamma)[0].value == pytest.approx(expected, rel=1e-10)


def test_dawis_matches_the_definition_on_synthetic_traces():
    tr = simulate_synthetic(THREE, runs=2, robots=2, steps=40, seed=5)
    target = with_p(THREE, 2, 0, 0.5)
    expected = _dawis_reference(THREE, target, tr, 0.9)
    assert estimate("dawis", THREE, [target], tr, gamma=0.9)[0].value == pytest.approx(expected, rel=1e-9)
