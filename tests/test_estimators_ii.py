"""Estimators that survive drastic mutations: `mis`, `model`, `dr`, `wdr` (issue 7).

Known answers come from the synthetic world with physical timing (`SyntheticEnv(lag=1)`: the module
run at t drives the sensors and reward of t+1), where (ground, neighbours) is exactly a Markov chain
driven by the executed module: the model's assumptions hold, and the truth of any target is what
simulating it gives. Everything is seeded; tolerances are stated where they are used.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from test_estimators import THREE, subset_runs, with_p

import estimators.model_based as model_based
from estimators import EstimatorError, Neighbourhood, estimate
from estimators._core import _check_options, get_estimator
from estimators._envmodel import EnvModel, env_coding, landmark_age, memory_bit, steps_since_entry
from estimators._synthetic import SyntheticEnv, simulate_synthetic, true_mean_score
from sim.fsm import Behaviour, remove_state

NEW = ["mis", "model", "dr", "wdr"]
ENV = SyntheticEnv(lag=1)
STEPS, ROBOTS = 40, 5
# a drastic parameter change (leave exploration 4x more often, stay in phototaxis 4x longer), a removal
# that changes the structure, and a behaviour change to a module the behaviour also runs elsewhere
DRASTIC = with_p(with_p(THREE, 0, 1, 0.4), 2, 0, 0.05)
REMOVAL = remove_state(THREE, 1)
BEHAVIOUR = dataclasses.replace(THREE, states=(THREE.states[0], dataclasses.replace(
    THREE.states[1], behaviour=Behaviour.PHOTOTAXIS), THREE.states[2]))
TARGETS = [DRASTIC, REMOVAL, BEHAVIOUR]


def _truth(target) -> tuple[float, float]:
    return true_mean_score(getattr(target, "fsm", target), robots=ROBOTS, steps=STEPS, runs=20000, seed=7, env=ENV)


@pytest.fixture(scope="module")
def world():
    """Behaviour traces (3000 runs x 5 robots x 40 steps) and the truth of each target."""
    return simulate_synthetic(THREE, runs=3000, robots=ROBOTS, steps=STEPS, seed=8, env=ENV), \
        [_truth(t) for t in TARGETS]


@pytest.fixture(scope="module")
def small():
    return simulate_synthetic(THREE, runs=8, robots=4, steps=150, seed=5, env=ENV)


def _stats(name: str, traces, targets, **options):
    info = get_estimator(name)
    nb = Neighbourhood(THREE, targets, traces)
    opts = _check_options(info, options)
    opts["reward"] = nb.resolve_reward(opts["reward"])
    return info.func(nb, opts)


# ---------------------------------------------------------------------------------------------
# Target == behaviour


def test_identity_on_synthetic_traces(world):
    """mis (with its baseline) gives F_bar exactly; model, dr and wdr within 1 % (the model is
    exact in this world; dr/wdr add zero-mean corrections of the decisions' V - Q)."""
    traces, _ = world
    naive = traces.mean_score
    assert estimate("mis", THREE, [THREE], traces)[0].value == pytest.approx(naive, rel=1e-12)
    for name in ("model", "dr", "wdr"):
        assert estimate(name, THREE, [THREE], traces)[0].value == pytest.approx(naive, rel=0.01), name
    assert estimate("mis", THREE, [THREE], traces, baseline=False)[0].value == pytest.approx(naive, rel=0.01)


def test_identity_on_simulator_traces():
    """Real (non-Markov) world, aggregation, 8 runs x 20 robots x 400 steps: mis exactly (its
    baseline); dr and wdr within 10 % (their deviation, the sum of V - Q over the decisions, has mean
    zero: about +-3 % here); the model within 20 % (its abstraction error, 5-10 % here)."""
    runner = pytest.importorskip("sim.runner")
    traces = runner.run_many(THREE, "aggregation", list(range(1, 9)), steps=400)
    naive = traces.mean_score
    assert naive > 0
    values = {name: estimate(name, THREE, [THREE], traces)[0].value for name in NEW}
    assert values["mis"] == pytest.approx(naive, rel=1e-12)
    assert values["dr"] == pytest.approx(naive, rel=0.1) and values["wdr"] == pytest.approx(naive, rel=0.1)
    assert values["model"] == pytest.approx(naive, rel=0.2)
    assert estimate("mis", THREE, [THREE], traces, tail=10, buckets=3)[0].value == pytest.approx(naive, rel=1e-12)


# ---------------------------------------------------------------------------------------------
# Convergence to the truth where the model's assumptions hold


@pytest.mark.parametrize("name, which", [("model", [0, 1, 2]), ("mis", [0, 1])])
def test_converges_to_the_truth(world, name, which):
    """On 3000 runs the estimate is within 4 standard errors (bootstrap SE of the estimate and the
    truth's Monte Carlo SE) of the truth, and 20 datasets of 30 runs err 4 x more on average. `mis`
    cannot see the behaviour change (target 2), the model can."""
    traces, truths = world
    targets = [TARGETS[k] for k in which]
    big = estimate(name, THREE, targets, traces, ci=True, n_boot=100, level=0.6827)
    smalls = np.array([[p.value for p in estimate(name, THREE, targets, subset_runs(traces, np.arange(k, k + 30)))]
                       for k in range(0, 600, 30)])
    for j, k in enumerate(which):
        truth, se_truth = truths[k]
        lo, hi = big[j].interval
        se = (hi - lo) / 2
        assert abs(big[j].value - truth) <= 4 * np.hypot(se, se_truth), (name, k, big[j].value, truth, se)
        assert abs(big[j].value - truth) < np.mean(np.abs(smalls[:, j] - truth)) / 4, (name, k)
    assert abs(traces.mean_score - truths[0][0]) > 0.1  # the targets really differ from the behaviour


def test_behaviour_changes_are_seen_by_the_model_only(world):
    traces, truths = world
    truth = truths[2][0]
    naive = traces.mean_score
    assert truth - naive > 1.0  # phototaxis instead of stop earns much more
    model = estimate("model", THREE, [BEHAVIOUR], traces)[0]
    assert model.value == pytest.approx(truth, rel=0.03)
    assert model.extra["changed_module_states"] == 1 and model.extra["states_without_module_data"] == 0
    for name in ("mis", "cwpdis"):  # identical transition likelihoods: IS sees the behaviour's value
        assert estimate(name, THREE, [BEHAVIOUR], traces)[0].value == pytest.approx(naive, rel=1e-9)
    # dr / wdr give zero weight from the first step in the changed state: the model answers there
    for name in ("dr", "wdr"):
        assert estimate(name, THREE, [BEHAVIOUR], traces)[0].value == pytest.approx(truth, rel=0.05), name


def test_a_module_never_executed_is_flagged(small):
    """No data on a module: same code with another parameter -> that code's data; a changed state ->
    the module it replaced (as blind as IS there: the prediction is the behaviour's own model's);
    a new state -> all modules pooled."""
    from sim.fsm import State, Transition, Variant

    never = dataclasses.replace(THREE, states=THREE.states[:2] + (dataclasses.replace(
        THREE.states[2], behaviour=Behaviour.REPULSION, param=3.0),))
    other_param = dataclasses.replace(THREE, states=(dataclasses.replace(THREE.states[0], param=50),)
                                      + THREE.states[1:])
    added = dataclasses.replace(THREE, states=THREE.states[:2] + (dataclasses.replace(
        THREE.states[2], transitions=THREE.states[2].transitions + (Transition(3, 5, 0.1),)),
        State(Behaviour.REPULSION, 2.0, (Transition(0, 5, 0.2),))))
    added = Variant(added, (0, 1, 2), "add state 3 (repulsion)")
    a, b, c, same = estimate("model", THREE, [never, other_param, added, THREE], small)
    assert a.extra["states_as_replaced_module"] == 1 and a.extra["states_pooled_model"] == 0
    assert a.value == pytest.approx(same.value, rel=1e-12)
    assert b.extra["states_without_module_data"] == 1 and b.extra["states_as_replaced_module"] == 0
    assert c.extra["states_pooled_model"] == 1 and np.isfinite(c.value)


# ---------------------------------------------------------------------------------------------
# Doubly robust: unbiased whatever the model


DR_STEPS = 20
MILD = with_p(with_p(THREE, 2, 0, 0.12), 0, 1, 0.15)


@pytest.fixture(scope="module")
def dr_world():
    truth = true_mean_score(MILD, robots=ROBOTS, steps=DR_STEPS, runs=40000, seed=21, env=ENV)
    return truth, simulate_synthetic(THREE, runs=4000, robots=ROBOTS, steps=DR_STEPS, seed=22, env=ENV)


def _constant_model(data, table, weights, prior):
    """A deliberately wrong model: every environment state equally likely next, reward rate 0.3."""
    w = np.atleast_2d(weights)
    B, tau, Q, X = w.shape[0], data.warmup + 1, len(table.keys), data.coding.X
    return EnvModel(np.full((B, tau, Q, X, X), 1.0 / X), np.full((B, tau, Q, X), 0.3), np.full((B, X), 1.0 / X),
                    np.zeros(B))


def _swapped_model(data, table, weights, prior):
    """A deliberately wrong model fitted on other data: each module gets the next module's answers."""
    m = _REAL_FIT(data, table, weights, prior)
    perm = np.roll(np.arange(len(table.keys)), 1)
    return EnvModel(m.env[:, :, perm], m.rate[:, :, perm], m.p0, m.r0)


_REAL_FIT = model_based.fit


@pytest.mark.parametrize("wrong, options", [(_constant_model, {}), (_swapped_model, {}),
                                            (_swapped_model, {"entry_age": "1,3"})])
def test_dr_is_unbiased_with_a_wrong_model(dr_world, monkeypatch, wrong, options):
    """Full weights, per-robot credit of independent robots: DR within 4 batch SEs of the truth even
    though the model alone is off (checked: the wrong model's own prediction misses by > 4 SEs)."""
    (truth, se_truth), traces = dr_world
    monkeypatch.setattr(model_based, "fit", wrong)
    parts = np.array_split(np.arange(traces.runs), 20)
    values = [estimate("dr", THREE, [MILD], subset_runs(traces, p), **options)[0].value for p in parts]
    value = estimate("dr", THREE, [MILD], traces, **options)[0].value
    se = float(np.std(values, ddof=1) / np.sqrt(len(parts)))
    assert abs(value - truth) <= 4 * np.hypot(se, se_truth), (value, truth, se)
    wrong_model = estimate("model", THREE, [MILD], traces)[0].value
    assert abs(wrong_model - truth) > 4 * np.hypot(se, se_truth)


# ---------------------------------------------------------------------------------------------
# Bootstrap: exact combine, first-order resampling, coverage


@pytest.mark.parametrize("name, options", [("mis", {}), ("mis", {"tail": 5, "baseline": False, "buckets": 3}),
                                           ("model", {}), ("model", {"memory": False}), ("dr", {}),
                                           ("wdr", {"window": 10}), ("model", {"entry_age": "1,3"}),
                                           ("dr", {"entry_age": 2}), ("model", {"age": "2,5"})])
def test_first_order_bootstrap_matches_the_exact_recomputation(small, name, options):
    """`bootstrap(counts)` (used for intervals) agrees with `combine(counts)` (exact refit) to first
    order: derivatives in one run's weight by finite differences, and a 20 % perturbation of all."""
    stats = _stats(name, small, [with_p(THREE, 0, 1, 0.3), remove_state(THREE, 2), remove_state(THREE, 0)],
                   **options)
    ones = np.ones((1, small.runs))
    bump = ones.copy()
    bump[0, 3] += 1e-3
    spread = 1 + 0.2 * np.random.default_rng(0).standard_normal((1, small.runs))
    for st in stats:
        v = st.combine(ones)[0]
        assert st.bootstrap(ones)[0] == pytest.approx(v, rel=1e-9)
        exact = (st.combine(bump)[0] - v) / 1e-3
        first = (st.bootstrap(bump)[0] - v) / 1e-3
        assert first == pytest.approx(exact, rel=2e-3, abs=2e-3 * max(1.0, abs(v)))
        assert st.bootstrap(spread)[0] == pytest.approx(st.combine(spread)[0], rel=0.02, abs=0.02)


def test_every_estimator_returns_an_interval(small):
    """Old and new: `ci=True` gives a bootstrap interval over runs that holds the point estimate."""
    from estimators import list_estimators

    for name in [d["name"] for d in list_estimators()]:
        for p in estimate(name, THREE, [with_p(THREE, 0, 1, 0.3), remove_state(THREE, 0)], small, ci=True,
                          n_boot=50, seed=4):
            lo, hi = p.interval
            assert lo <= p.value <= hi or np.isclose(lo, p.value) or np.isclose(hi, p.value), (name, p)


def test_bootstrap_intervals_cover(world):
    """Over 24 disjoint datasets of 40 runs, the 90 % intervals of model and mis cover the truth of
    the drastic target at least 18 times (expected ~21.6; P(< 18 | 0.9) ~ 0.3 %)."""
    traces, truths = world
    truth = truths[0][0]
    for name in ("model", "mis"):
        covered = 0
        for k in range(24):
            p = estimate(name, THREE, [DRASTIC], subset_runs(traces, np.arange(40 * k, 40 * k + 40)), ci=True,
                         n_boot=100, level=0.9, seed=k)[0]
            covered += p.interval[0] <= truth <= p.interval[1]
        assert covered >= 18, (name, covered)


# ---------------------------------------------------------------------------------------------
# Options and small pieces


@pytest.mark.parametrize("name, options, match", [
    ("model", {"prior": 0}, "prior"), ("model", {"k_clip": -1}, "k_clip"), ("model", {"memory": 1}, "memory"),
    ("model", {"age": "100,20"}, "age"), ("model", {"age": 0}, "age"), ("wdr", {"age": "a,b"}, "age"),
    ("model", {"age": 1.5}, "age"), ("model", {"entry_age": "3,3"}, "entry_age"),
    ("dr", {"age": 5, "entry_age": 5}, "one age class at most"),
    ("dr", {"window": 0}, "window"), ("mis", {"buckets": 0}, "buckets"), ("mis", {"tail": 1.5}, "tail"),
    ("mis", {"baseline": "yes"}, "baseline"), ("mis", {"gamma": 0.9}, "no option 'gamma'"),
])
def test_bad_options(small, name, options, match):
    with pytest.raises(EstimatorError, match=match):
        estimate(name, THREE, [THREE], small, **options)


def test_reward_auto_uses_the_credit_when_there_is_one(small):
    a = estimate("model", THREE, [DRASTIC], small)[0].value
    assert a == pytest.approx(estimate("model", THREE, [DRASTIC], small, reward="credit")[0].value)
    no_credit = dataclasses.replace(small, credit=None)
    b = estimate("model", THREE, [DRASTIC], no_credit)[0].value
    assert b == pytest.approx(estimate("model", THREE, [DRASTIC], small, reward="swarm")[0].value)


def test_memory_bit():
    g = np.array([[1, 1, 0, 1, 1, 2, 1, 0]])
    assert memory_bit(g).tolist() == [[0, 0, 1, 1, 1, 0, 0, 1]]


def test_landmark_age():
    g = np.array([[1, 1, 0, 1, 1, 1, 2, 1, 1, 1, 1, 1]])
    # ages: never seen, never seen, 0, 1, 2, 3, 0, 1, 2, 3, 4, 5; classes split at 2 and 4
    assert landmark_age(g, (2, 4)).tolist() == [[2, 2, 0, 0, 1, 1, 0, 0, 1, 1, 2, 2]]


def test_steps_since_entry():
    checked = np.array([[False, True, True, False, False, True, True, True]])
    assert steps_since_entry(checked).tolist() == [[0, 1, 2, 0, 0, 1, 2, 3]]


def test_entry_age_codes_the_next_step_as_if_the_robot_stayed():
    g = np.ones((1, 1, 6), dtype=np.int64)
    checked = np.array([[[False, True, True, False, True, True]]])
    c = env_coding(g, np.zeros_like(g), 5, False, checked=checked, entry_age=(1, 2))
    # ages 0 1 2 0 1 2 -> classes 0 1 2 0 1 2; staying, the next step's classes are 1 2 2 1 2
    assert c.age[c.x].tolist() == [[[0, 1, 2, 0, 1, 2]]] and c.age[c.x_next].tolist() == [[[1, 2, 2, 1, 2]]]
    assert c.reset.tolist() == [0, 0, 0] and env_coding(g, g, 5, False, (3,)).reset.tolist() == [0, 1]


FRESH = SyntheticEnv(lag=1, max_neighbours=3, fresh=3, fresh_reward=(0.4, 0.0, 0.4, 0.4, 0.4, 0.4))


def test_entry_age_learns_a_world_that_remembers_the_entry():
    """A world that pays a module more in its first 3 steps after entry: targets that switch state more (or
    less) often earn more (less). The plain model transfers the base's mix of fresh and settled steps and
    misses by more than 4 SEs; with exact entry ages up to 3 it is within 4 SEs of the truth. (Few x and no
    warm-up classes: the per-run counts of 3,000 runs stay small.)"""
    traces = simulate_synthetic(THREE, runs=3000, robots=ROBOTS, steps=STEPS, seed=31, env=FRESH)
    targets = [with_p(THREE, 2, 0, 0.6), with_p(THREE, 0, 0, 0.1)]
    truths = [true_mean_score(t, robots=ROBOTS, steps=STEPS, runs=20000, seed=32, env=FRESH) for t in targets]
    small_x = {"warmup": 0, "memory": False}
    plain = estimate("model", THREE, targets, traces, entry_age="", **small_x)
    aged = estimate("model", THREE, targets, traces, entry_age="1,2,3", ci=True, n_boot=100, level=0.6827,
                    **small_x)
    for p, a, (truth, se_truth) in zip(plain, aged, truths, strict=True):
        se = np.hypot((a.interval[1] - a.interval[0]) / 2, se_truth)
        assert abs(a.value - truth) <= 4 * se, (a.value, truth, se)
        assert abs(p.value - truth) > 4 * se, (p.value, truth, se)
    assert truths[0][0] > traces.mean_score + 0.5 and truths[1][0] < traces.mean_score - 0.5


def test_age_classes_refine_the_environment_states():
    rng = np.random.default_rng(3)
    g, n = rng.integers(0, 3, (2, 4, 300)), rng.integers(0, 8, (2, 4, 300))
    plain, aged = env_coding(g, n, 5, True), env_coding(g, n, 5, True, (3, 10))
    # every aged state lies in exactly one plain state, and its back-off cells are the plain state's
    plain_of = {(a, b): None for a, b in zip(aged.x.ravel(), plain.x.ravel(), strict=True)}
    assert len({a for a, _ in plain_of}) == len(plain_of) and aged.X == 3 * plain.X
    for a, b in plain_of:
        assert (aged.ground[a], aged.neighbours[a], aged.memory[a]) == \
            (plain.ground[b], plain.neighbours[b], plain.memory[b])
    assert set(aged.age.tolist()) <= {0, 1, 2} and not plain.age.any()


def test_an_age_class_that_never_changes_changes_nothing(small):
    """All floors gray: every step is in the oldest landmark-age class, so the aged x are the plain x relabelled
    (plus unseen twins without data) and the model must predict as without the age."""
    gray = dataclasses.replace(small, ground=np.ones_like(small.ground))
    targets = [DRASTIC, REMOVAL, BEHAVIOUR]
    plain = estimate("model", THREE, targets, gray, entry_age="")
    aged = estimate("model", THREE, targets, gray, age="5,50")
    assert [a.value for a in aged] == pytest.approx([p.value for p in plain], rel=1e-9)


def test_the_entry_age_is_the_default_unless_a_landmark_age_is_asked_for(small):
    """entry_age="auto" (the default) is DEFAULT_ENTRY_AGE; with `age` set it is off; "" turns it off."""
    targets = [DRASTIC, REMOVAL, BEHAVIOUR]
    values = {k: [p.value for p in estimate("model", THREE, targets, small, **o)] for k, o in {
        "default": {}, "explicit": {"entry_age": ",".join(map(str, model_based.DEFAULT_ENTRY_AGE))},
        "plain": {"entry_age": ""}, "landmark": {"age": "5,20"},
        "landmark only": {"age": "5,20", "entry_age": ""}}.items()}
    assert values["default"] == values["explicit"] and values["default"] != values["plain"]
    assert values["landmark"] == values["landmark only"] != values["plain"]


def test_age_option_runs_and_changes_the_model(small):
    plain = estimate("model", THREE, [DRASTIC, REMOVAL], small)
    aged = estimate("model", THREE, [DRASTIC, REMOVAL], small, age="5,20")
    assert estimate("model", THREE, [DRASTIC, REMOVAL], small, age=[5, 20])[0].value == aged[0].value
    assert all(np.isfinite(p.value) for p in aged) and [p.value for p in aged] != [p.value for p in plain]
    wdr_aged, wdr = (estimate("wdr", THREE, [DRASTIC], small, **o)[0].value for o in ({"age": 20}, {}))
    assert wdr_aged != wdr


# ---------------------------------------------------------------------------------------------
# Ranking by the lower confidence bound, end to end


TINY = dict(mission="aggregation", budget=30, top_k=2, neighbours=5, runs=3, steps=60, robots=6, seed=5,
            rank_by="lcb", population=3, test_runs=0)


@pytest.mark.parametrize("name", ["model", "mis", "wdr", "dwis"])
def test_search_ranks_by_the_lower_bound(tmp_path, name):
    import json

    from optimizer import SearchConfig, search

    search(SearchConfig(**TINY, estimator=name, estimator_options={"n_boot": 50}), tmp_path)
    log = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    hoods = [e for e in log if e["event"] == "neighbourhood"]
    assert hoods
    ranked = 0
    for e in hoods:  # the visible candidates raced are the first by the lower bound of their predicted gain
        cands = e["candidates"]
        visible = [i for i, c in enumerate(cands) if c["evidence"] == "visible"]
        raced = [i for i, slot in zip(e["chosen"], e["slots"], strict=True) if slot == "visible"]
        by_lower = sorted(visible, key=lambda i: (-cands[i]["lower"], -cands[i]["delta"], i))
        assert raced == by_lower[: len(raced)]
        ranked += len(raced)
    assert ranked


def test_cli_search_rank_by_lcb(tmp_path, capsys):
    import json

    from optimizer.cli import main

    with pytest.raises(SystemExit) as info:
        main(["search", "--mission", "aggregation", "--budget", "9", "--runs", "3", "--steps", "60", "--robots", "6",
              "--neighbours", "4", "--top-k", "2", "--estimator", "mis", "--rank-by", "lcb", "-O", "n_boot=30",
              "-O", "tail=5", "--out", str(tmp_path / "run"), "--json"])
    assert info.value.code in (0, None)
    assert json.loads(capsys.readouterr().out)["estimator"] == "mis"
    log = [json.loads(line) for line in (tmp_path / "run" / "events.jsonl").read_text().splitlines()]
    assert all("interval" in c for e in log if e["event"] == "neighbourhood" for c in e["candidates"])


def test_search_ranks_by_the_spread_of_the_predicted_gain(tmp_path):
    """`--rank-by spread`: the visible slots take the widest bootstrap intervals of delta (the log holds both ends)."""
    import json

    from optimizer import SearchConfig, search

    search(SearchConfig(**{**TINY, "rank_by": "spread"}, estimator="dwis", estimator_options={"n_boot": 50}),
           tmp_path)
    log = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    ranked = 0
    for e in (e for e in log if e["event"] == "neighbourhood"):
        cands = e["candidates"]
        visible = [i for i, c in enumerate(cands) if c["evidence"] == "visible"]
        assert all(cands[i]["lower"] <= cands[i]["upper"] for i in visible)
        raced = [i for i, slot in zip(e["chosen"], e["slots"], strict=True) if slot == "visible"]
        by_spread = sorted(visible, key=lambda i: (cands[i]["lower"] - cands[i]["upper"], -cands[i]["delta"], i))
        assert raced == by_spread[: len(raced)]
        ranked += len(raced)
    assert ranked
