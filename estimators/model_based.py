"""Model-based and doubly robust estimators: `model`, `dr` (per-decision DR) and `wdr` (weighted DR).

`model` learns from the behaviour's traces how the environment answers each behaviour module (see
`estimators._envmodel`) and propagates the target FSM's exact transition table through that model
for T steps. It needs no importance weights, so it sees what IS cannot: changed behaviour modules,
added states, transitions the behaviour never took. Its error is the model's (the robot's
environment state x = (ground, neighbours[, memory]) is not Markov in a real arena).

`dr` and `wdr` (Jiang & Li 2016; Thomas & Brunskill 2016) use the model's value functions as a
control variate for per-decision IS: with w_{0:t} = prod_{u<=t} rho_u (`window=L`: the last L
ratios only), per robot episode

    DR = r_0 + V_0(z_0) + sum_{t=0}^{T-2} w_{0:t} (r_{t+1} + V_{t+1}(z_{t+1}) - Q_t(z_t, s_{t+1})),

z_t = (target state, entry flag, x_t), V and Q from the model; N times its mean predicts the score.
It is unbiased for any model when the weights are full (with per-robot credit), since V_t(z) =
sum_a pi(a | z) Q_t(z, a) holds exactly. `wdr` normalises the weights over all episodes at each t
(0 where they all vanish: the model alone).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from estimators import per_decision as _per_decision  # noqa: F401  (the IS estimators register first)
from estimators._core import (
    EstimatorError,
    FloatArray,
    Neighbourhood,
    RunStats,
    decision_log_weights,
    register_estimator,
    run_mean,
    run_sum,
    safe_div,
)
from estimators._envmodel import (
    OWN,
    POOLED,
    REPLACED,
    Chains,
    EnvData,
    EnvModel,
    ModuleTable,
    adjoint,
    backward,
    chains,
    env_data,
    fit,
    module_key,
    module_table,
    start_measure,
)

MODEL_OPTIONS: dict[str, Any] = {"reward": "auto", "prior": 5.0, "k_clip": 5, "memory": True, "warmup": 6,
                                 "objective": "auto", "age": "", "entry_age": "auto"}
# The entry age classes "auto" stands for unless `age` is set: chosen and preregistered in
# benchmarks/analyses/model_age.py (--test entry), where they lifted the within-base Spearman on removals by
# +0.28 [0.04, 0.56] over 24 bases.
DEFAULT_ENTRY_AGE = (1, 2, 4, 16)
OBJECTIVES = ("auto", "sum", "final")
FINAL_WINDOW = 10  # a final level's rates come from the last 1/10 of the transitions
DELTA_BYTES = 128e6  # memory for one chunk of targets' per-step DR corrections (float32)
BOOT_BYTES = 256e6  # memory for one chunk of bootstrap models


def age_edges(value: Any, option: str = "age") -> tuple[int, ...]:
    """The `age` or `entry_age` option as age class edges (`estimators._envmodel.env_coding`): "" or None
    for none, else increasing step counts > 0, as "20,100,400", a single integer or a sequence of integers."""
    if value is None or (isinstance(value, str) and not value.strip()):
        return ()
    if isinstance(value, str):
        parts: Any = value.split(",")
    elif isinstance(value, int | np.integer) and not isinstance(value, bool):
        parts = [value]
    elif isinstance(value, list | tuple):
        parts = value
    else:
        raise EstimatorError(f"{option}={value!r}: expected increasing step counts > 0, e.g. {option}=20,100,400")
    try:
        edges = tuple(int(str(p).strip()) if not isinstance(p, bool) else -1 for p in parts)
    except ValueError:
        edges = ()
    if not edges or any(e <= 0 for e in edges) or any(b <= a for a, b in zip(edges, edges[1:], strict=False)):
        raise EstimatorError(f"{option}={value!r}: expected increasing step counts > 0, e.g. {option}=20,100,400")
    return edges


def age_classes_of(opts: Mapping[str, Any]) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """The (landmark age, entry age) edges the options ask for. entry_age="auto" (the default) is
    DEFAULT_ENTRY_AGE, or none when `age` is set; entry_age="" turns the entry age off."""
    age, entry = opts["age"], opts["entry_age"]
    if isinstance(entry, str) and entry.strip() == "auto":
        return age_edges(age), (() if age_edges(age) else DEFAULT_ENTRY_AGE)
    if age_edges(age) and age_edges(entry, "entry_age"):
        raise EstimatorError(f"age={age!r} and entry_age={entry!r}: one age class at most")
    return age_edges(age), age_edges(entry, "entry_age")


def check_model_options(opts: Mapping[str, Any]) -> None:
    """The model's own options: prior > 0, k_clip and warmup integers >= 0, memory a bool, age edges (a
    landmark age or an entry age, not both)."""
    age_classes_of(opts)
    prior, k_clip, memory = opts["prior"], opts["k_clip"], opts["memory"]
    warmup = opts["warmup"]
    if isinstance(warmup, bool) or not isinstance(warmup, int | np.integer) or warmup < 0:
        raise EstimatorError(f"warmup={warmup!r}: expected an integer >= 0")
    if opts["objective"] not in OBJECTIVES:
        raise EstimatorError(f"objective={opts['objective']!r}: expected one of {', '.join(OBJECTIVES)}")
    if isinstance(prior, bool) or not isinstance(prior, int | float | np.integer | np.floating) or \
            not np.isfinite(prior) or prior <= 0:
        raise EstimatorError(f"prior={prior!r}: expected a pseudo-count > 0")
    if isinstance(k_clip, bool) or not isinstance(k_clip, int | np.integer) or k_clip < 0:
        raise EstimatorError(f"k_clip={k_clip!r}: expected an integer >= 0")
    if not isinstance(memory, bool | np.bool_):
        raise EstimatorError(f"memory={memory!r}: expected True or False")


@dataclass(frozen=True)
class ModelSetup:
    """What every model-based estimator needs: the behaviour's statistics, the module table, the
    targets' chains, per target where its modules' models come from, and `changed[k][s]`: behaviour
    state s runs another module in target k (its traces say nothing about the target there)."""

    data: EnvData
    table: ModuleTable
    chains: Chains
    extra: list[dict[str, float]]
    changed: list[np.ndarray]
    final: bool  # the score is the final level (rates count at the last step only), see `final_objective`


def final_objective(nb: Neighbourhood, opts: Mapping[str, Any]) -> bool:
    """Whether the score is modelled as a final level rather than a sum of per-step rewards.

    "auto": a level when some per-robot reward is negative (aggregation: o_t is the fraction on the
    winning spot and r_t = o_t - o_{t-1}; a robot's credit is +-1/N as it enters or leaves). Summing
    a model's per-step rates of such increments over T steps does not telescope as the data do (the
    entry and the exit are lagged differently from the ground class), so it drifts; the final level,
    modelled as E[level_{t+1} | module, x_t] and counted at the last step, does not.
    """
    if opts["objective"] != "auto":
        return opts["objective"] == "final"
    return bool(np.any(nb.step_reward(opts["reward"]) < 0))


def model_reward(nb: Neighbourhood, opts: Mapping[str, Any], final: bool) -> FloatArray:
    """What the model's rates are fitted on: the per-robot reward r_t, or its running sum (the level)."""
    r = nb.step_reward(opts["reward"])
    return np.cumsum(r, axis=-1) if final else r


def model_setup(nb: Neighbourhood, opts: Mapping[str, Any]) -> ModelSetup:
    """Per-behaviour statistics (cached in the neighbourhood) and the targets' chains."""
    check_model_options(opts)
    reward, k_clip, memory = nb.resolve_reward(opts["reward"]), int(opts["k_clip"]), bool(opts["memory"])
    warmup, (age, entry_age) = int(opts["warmup"]), age_classes_of(opts)
    final = final_objective(nb, opts)
    late = max(0, nb.T - 1 - max(1, (nb.T - 1) // FINAL_WINDOW)) if final else 0
    data = nb.cached(("env_data", reward, k_clip, memory, warmup, final, age, entry_age),
                     lambda: env_data(nb.traces, nb.behaviour, model_reward(nb, opts, final), k_clip, memory, warmup,
                                      rate_from=late, age=age, entry_age=entry_age))
    own = [data.keys.index(module_key(s)) for s in nb.behaviour.states]
    needed = []  # per target and state: (module, the behaviour module it replaces, or -1 for a new state)
    for t in nb.targets:
        pre = {int(m): s for s, m in enumerate(t.state_map) if m >= 0}
        needed.append([(module_key(st), own[pre[j]] if j in pre else -1) for j, st in enumerate(t.fsm.states)])
    table = module_table(data, [n for ns in needed for n in ns])
    tables = [nb._table(t.fsm, "automode") for t in nb.targets]  # the chain needs a distribution
    ch = chains(tables, [[table.index(*n) for n in ns] for ns in needed], data.coding)
    extra, changed = [], []
    own_keys = [module_key(s) for s in nb.behaviour.states]
    for t, ns in zip(nb.targets, needed, strict=True):
        kinds = np.array([table.kind[table.index(*n)] for n in ns])
        changed.append(np.array([m >= 0 and ns[m][0] != own_keys[s] for s, m in enumerate(t.state_map)]))
        extra.append({"states_without_module_data": float(np.sum(kinds != OWN)),
                      "states_as_replaced_module": float(np.sum(kinds == REPLACED)),
                      "states_pooled_model": float(np.sum(kinds == POOLED)),
                      "changed_module_states": float(changed[-1].sum()), "final_level": float(final)})
    return ModelSetup(data, table, ch, extra, changed, final)


def refits(st: ModelSetup, counts: FloatArray, prior: float, point: EnvModel):
    """Yield (rows, model refitted on those rows of run counts minus the point model), chunk by chunk."""
    for rows in _chunks(counts.shape[0], 8.0 * 6 * point.env[0].size, BOOT_BYTES):
        m = fit(st.data, st.table, counts[rows], prior)
        yield rows, EnvModel(m.env - point.env, m.rate - point.rate, m.p0 - point.p0, m.r0 - point.r0)


def memo(func: Callable[[FloatArray], FloatArray]) -> Callable[[FloatArray], FloatArray]:
    """Remember the last call: every target's RunStats shares one computation for all targets."""
    last: dict[str, Any] = {}

    def wrapped(counts: FloatArray) -> FloatArray:
        c = np.atleast_2d(np.asarray(counts, dtype=np.float64))
        key = (c.shape, c.tobytes())
        if last.get("key") != key:
            last["key"], last["value"] = key, func(c)
        return last["value"]
    return wrapped


def _paired(G: FloatArray, d: FloatArray) -> FloatArray:
    """out[b, k] = sum of G[k] * d[b] over all their axes: one BLAS product (einsum's C loop took minutes)."""
    return (G.reshape(G.shape[0], -1) @ d.reshape(d.shape[0], -1).T).T


def _chunks(total: int, per_item_bytes: float, budget: float) -> list[slice]:
    size = max(1, int(budget // max(per_item_bytes, 1.0)))
    return [slice(lo, min(total, lo + size)) for lo in range(0, total, size)]


# ---------------------------------------------------------------------------------------------
# model


@register_estimator("model", "model-based: learn P(x' | module, x) and reward rates from the traces, propagate "
                    "the target FSM through them (options prior, k_clip, memory, age, entry_age)", MODEL_OPTIONS,
                    needs_rewards=True)
def model(nb: Neighbourhood, opts: Mapping[str, Any]) -> list[RunStats]:
    st = model_setup(nb, opts)
    prior, T, N, K = float(opts["prior"]), nb.T, nb.N, len(nb.targets)
    r0_weight = 0.0 if st.final and T > 1 else 1.0  # a final level already holds the start

    @memo
    def values(c: FloatArray) -> FloatArray:
        out = np.empty((c.shape[0], K))
        for b, row in enumerate(c):
            m = fit(st.data, st.table, row[None], prior)
            lam0, _ = backward(m.env[0], m.rate[0], st.chains, T, final_only=st.final)
            out[b] = N * (r0_weight * m.r0[0] + lam0[:, 0, 1, :] @ m.p0[0])
        return out

    @memo
    def first_order(c: FloatArray) -> FloatArray:
        """Each resample's model refitted exactly; its propagation to first order around the point model."""
        point = fit(st.data, st.table, np.ones((1, nb.E)), prior)
        G, Gr, lam = adjoint(point.env[0], point.rate[0], st.chains, T, start_measure(point.p0[0], st.chains),
                             final_only=st.final)
        lam0 = lam[:, 0, 1, :]
        value = r0_weight * point.r0[0] + lam0 @ point.p0[0]
        out = np.empty((c.shape[0], K))
        for rows, dm in refits(st, c, prior, point):
            dv = (_paired(G, dm.env) + _paired(Gr, dm.rate)
                  + dm.p0 @ lam0.T + r0_weight * dm.r0[:, None])
            out[rows] = N * (value[None, :] + dv)
        return out

    return [RunStats(lambda c, k=k: values(c)[:, k], None, st.extra[k], lambda c, k=k: first_order(c)[:, k])
            for k in range(K)]


# ---------------------------------------------------------------------------------------------
# dr, wdr


@dataclass(frozen=True)
class _Corrections:
    """Per target, what DR needs from the traces and one fitted model: base[e] = sum over run e's robots
    of r_0 + V_0(z_0), lw (runs, robots, T-1) the log weights of the decisions t = 0..T-2, lw_norm the
    same without the cut at changed modules (wdr's normaliser), and delta (runs, robots, T-1) =
    r_{t+1} + V_{t+1}(z_{t+1}) - Q_t(z_t, s_{t+1})."""

    base: FloatArray
    lw: FloatArray
    lw_norm: FloatArray
    delta: FloatArray


def _corrections(nb: Neighbourhood, st: ModelSetup, m: EnvModel, opts: Mapping[str, Any],
                 use: Callable[[int, _Corrections], Any]) -> list[Any]:
    """Run the model's backward recursion for chunks of targets, gathering each robot's DR terms on
    the way (no T x states table is stored), and hand each target's `_Corrections` to `use`."""
    tr, E, N, T = nb.traces, nb.E, nb.N, nb.T
    EN = E * N
    # time-major copies: each step's slice is contiguous
    x = np.ascontiguousarray(st.data.coding.x.reshape(EN, T).T).astype(np.intp)
    entry = np.ascontiguousarray((~tr.checked).reshape(EN, T).T).astype(np.intp)
    r = np.ascontiguousarray(np.broadcast_to(nb.step_reward(opts["reward"]), (E, N, T)).reshape(EN, T).T)
    if st.final:  # the final level as the only reward: DR stays unbiased, and the model's V is its forecast
        level = r.sum(axis=0)
        r = np.zeros_like(r)
        r[-1] = level
    state = np.ascontiguousarray(tr.state.reshape(EN, T).T)
    env, rate = m.env[0], m.rate[0]
    out: list[Any] = []
    for part in _chunks(len(nb.targets), 5.0 * EN * T, DELTA_BYTES):
        ks = range(len(nb.targets))[part]
        kc = len(ks)
        sub = st.chains.part(part)
        maps = np.stack([nb.targets[k].state_map for k in ks]).astype(np.int8)  # (kc, S_b), -1 = removed
        ms = np.ascontiguousarray(np.moveaxis(maps[:, state], 0, 1))  # (T, kc, EN) target state of every step
        delta = np.zeros((max(T - 1, 0), kc, EN), dtype=np.float32)
        S, X = sub.S, st.data.coding.X
        k_off = (np.arange(kc) * S)[:, None]

        def hook(t: int, lam_next: FloatArray, W: FloatArray, Rt: FloatArray, ms: Any = ms, k_off: Any = k_off,
                 delta: Any = delta, S: int = S, X: int = X) -> None:
            jt, jn = ms[t].astype(np.intp), ms[t + 1].astype(np.intp)
            bad = (jt < 0) | (jn < 0)  # in or into a removed state: its weight is 0 anyway
            kj = k_off + np.maximum(jt, 0)
            kn = k_off + np.maximum(jn, 0)
            v_next = np.take(lam_next, (kn * 2 + entry[t + 1]) * X + x[t + 1])  # flat indices: fast gathers
            q = np.take(Rt, kj * X + x[t]) + np.take(W, (kj * S + np.maximum(jn, 0)) * X + x[t])
            delta[t] = np.where(bad, 0.0, r[t + 1] + v_next - q)

        lam0, _ = backward(env, rate, sub, T, hook, final_only=st.final)
        v0 = lam0[:, 0, 1, :][:, x[0]]  # (kc, EN): the target starts in its state 0, entry step
        for j, k in enumerate(ks):
            base = (r[0] + v0[j]).reshape(E, N).sum(axis=1)
            d = np.ascontiguousarray(delta[:, j].T, dtype=np.float64).reshape(E, N, T - 1)
            lw, lw_norm = dr_log_weights(nb, st, k, opts)
            out.append(use(k, _Corrections(base, lw, lw_norm, d)))
    return out


def dr_log_weights(nb: Neighbourhood, st: ModelSetup, k: int, opts: Mapping[str, Any]
                   ) -> tuple[FloatArray, FloatArray]:
    """log w of the decisions t = 0..T-2 (runs, robots, T-1): the per-decision (or windowed) products of
    the exact ratios, cut to 0 from the first step a robot spends in a state whose module the target
    changed (what the traces show there is another module's world; the model answers instead); and
    the same without the cut (the target's robots in changed states count in wdr's normaliser: the
    cut weights no longer have expectation 1)."""
    full = decision_log_weights(nb.log_ratio(k, opts["likelihood"]), opts["window"])[..., : nb.T - 1]
    changed = st.changed[k]
    if not changed.any():
        return full, full
    logr = np.where(changed[nb.traces.state], -np.inf, nb.log_ratio(k, opts["likelihood"]))
    return decision_log_weights(logr, opts["window"])[..., : nb.T - 1], full


def _dr_sensitivity(nb: Neighbourhood, st: ModelSetup, m: EnvModel, opts: Mapping[str, Any],
                    weighted: bool) -> tuple[FloatArray, FloatArray]:
    """d DR / d model (G (K, Q, X, X), Gr (K, Q, X)) at the fitted model, with the weights held: the
    model enters DR through V_0 (weight 1/E per robot) and every term w (V_{t+1}(z_{t+1}) - Q_t)
    (weight w/E, or N w / sum w for wdr), i.e. a linear functional of the value functions."""
    tr, E, N, T = nb.traces, nb.E, nb.N, nb.T
    EN, K, S, X = E * N, len(nb.targets), st.chains.S, st.data.coding.X
    x = st.data.coding.x.reshape(EN, T).astype(np.int64)
    entry = (~tr.checked).reshape(EN, T).astype(np.int64)
    coef = np.zeros((K, EN, max(T - 1, 0)))
    for k in range(K):
        lw, lw_norm = dr_log_weights(nb, st, k, opts)
        if weighted:
            top = _per_t_scale(lw_norm)
            coef[k] = (N * safe_div(np.exp(lw - top), np.exp(lw_norm - top).sum(axis=(0, 1)))).reshape(EN, -1)
        else:
            with np.errstate(over="ignore"):
                coef[k] = (np.exp(lw) / E).reshape(EN, -1)
    coef = np.nan_to_num(coef, posinf=0.0)  # ordinary DR beyond floating point: no model term
    maps = np.stack([t.state_map for t in nb.targets])
    start = np.zeros((K, S, 2, X))
    target_start = np.bincount(x[:, 0], minlength=X) / E
    start[:, 0, 1, :] = target_start

    def source(t: int, part: slice) -> tuple[FloatArray, FloatArray]:
        kc = len(range(K)[part])
        ms = maps[part][:, tr.state.reshape(EN, T)[:, t:t + 2]]  # (kc, EN, 2)
        ok = (ms >= 0).all(axis=-1)
        c = np.where(ok, coef[part, :, t], 0.0)
        jt, jn = np.maximum(ms[..., 0], 0), np.maximum(ms[..., 1], 0)
        kk = np.arange(kc)[:, None]
        q = np.bincount((((kk * S + jt) * S + jn) * X + x[None, :, t]).ravel(), weights=c.ravel(),
                        minlength=kc * S * S * X).reshape(kc, S, S, X)
        m_next = np.bincount((((kk * S + jn) * 2 + entry[None, :, t + 1]) * X + x[None, :, t + 1]).ravel(),
                             weights=c.ravel(), minlength=kc * S * 2 * X).reshape(kc, S, 2, X)
        return q, m_next

    G, Gr, _ = adjoint(m.env[0], m.rate[0], st.chains, T, start, source, final_only=st.final)
    return G, Gr


def _per_t_scale(lw: FloatArray) -> FloatArray:
    """The largest finite log weight at each t (0 where none): a shift that keeps exp() in range."""
    top = lw.max(axis=(0, 1)) if lw.size else np.zeros(lw.shape[-1])
    return np.where(np.isfinite(top), top, 0.0)


def _ess_t(lw: FloatArray) -> FloatArray:
    """ESS of the weights over all episodes at each t: (sum w)^2 / sum w^2 (0 where all vanish)."""
    top = lw.max(axis=(0, 1)) if lw.size else np.zeros(lw.shape[-1])
    w = np.exp(lw - np.where(np.isfinite(top), top, 0.0))
    return safe_div(w.sum(axis=(0, 1)) ** 2, np.einsum("ent,ent->t", w, w))


def _dr_stats(c: _Corrections, weighted: bool) -> dict[str, Any]:
    """Per-run sums of one target's DR terms, on a log scale that cannot overflow."""
    if weighted:
        top = _per_t_scale(c.lw_norm)
        w = np.exp(c.lw - top)
        norm = w if c.lw_norm is c.lw else np.exp(c.lw_norm - top)
        return {"base": c.base, "a": np.einsum("ent,ent->et", w, c.delta), "b": norm.sum(axis=1)}
    finite = c.lw[np.isfinite(c.lw)]
    ref = float(finite.max()) if finite.size else 0.0
    return {"base": c.base, "corr": np.einsum("ent,ent->e", np.exp(c.lw - ref), c.delta), "ref": ref}


def _dr_value(s: dict[str, Any], counts: FloatArray, N: int) -> FloatArray:
    base = run_mean(counts, s["base"])
    if "a" in s:
        return base + N * safe_div(run_sum(counts, s["a"]), run_sum(counts, s["b"])).sum(axis=1)
    corr = run_mean(counts, s["corr"])
    with np.errstate(over="ignore", invalid="ignore"):
        return base + np.where(corr == 0, 0.0, corr * np.exp(s["ref"]))


def _doubly_robust(nb: Neighbourhood, opts: Mapping[str, Any], weighted: bool) -> list[RunStats]:
    st = model_setup(nb, opts)
    prior, N, K = float(opts["prior"]), nb.N, len(nb.targets)
    ess_t: dict[int, FloatArray] = {}

    def stats_for(weights: FloatArray, keep_ess: bool = False) -> list[dict[str, Any]]:
        m = fit(st.data, st.table, weights[None], prior)

        def use(k: int, c: _Corrections) -> dict[str, Any]:
            if keep_ess:
                ess_t[k] = _ess_t(c.lw)
            return _dr_stats(c, weighted)
        return _corrections(nb, st, m, opts, use)

    point = stats_for(np.ones(nb.E), keep_ess=True)

    @memo
    def values(c: FloatArray) -> FloatArray:
        out = np.empty((c.shape[0], K))
        for b, row in enumerate(c):
            stats = point if np.all(row == 1) else stats_for(row)
            out[b] = [float(_dr_value(s, row[None], N)[0]) for s in stats]
        return out

    @memo
    def first_order(c: FloatArray) -> FloatArray:
        """The IS part exactly on the resampled runs (model held); plus, to first order, the model's refit."""
        out = np.stack([_dr_value(s, c, N) for s in point], axis=1)
        model_point = fit(st.data, st.table, np.ones((1, nb.E)), prior)
        G, Gr = _dr_sensitivity(nb, st, model_point, opts, weighted)
        for rows, dm in refits(st, c, prior, model_point):
            out[rows] += _paired(G, dm.env) + _paired(Gr, dm.rate)
        return out

    out = []
    for k in range(K):
        e = ess_t[k]
        extra = {**st.extra[k], "ess_min": float(e.min()) if e.size else 0.0,
                 "ess_final": float(e[-1]) if e.size else 0.0}
        out.append(RunStats(lambda c, k=k: values(c)[:, k], float(e.mean()) if e.size else 0.0, extra,
                            lambda c, k=k: first_order(c)[:, k]))
    return out


_DR_OPTIONS = {**MODEL_OPTIONS, "window": None}


@register_estimator("dr", "per-decision doubly robust IS with the model's V and Q as control variate "
                    "(option window=L truncates the weights)", _DR_OPTIONS, needs_rewards=True)
def dr(nb: Neighbourhood, opts: Mapping[str, Any]) -> list[RunStats]:
    return _doubly_robust(nb, opts, weighted=False)


@register_estimator("wdr", "weighted doubly robust IS: DR with the weights normalised over episodes at each t "
                    "(option window=L)", _DR_OPTIONS, needs_rewards=True)
def wdr(nb: Neighbourhood, opts: Mapping[str, Any]) -> list[RunStats]:
    return _doubly_robust(nb, opts, weighted=True)
