"""Estimators beyond the seed (estimators.md section 3): OIS, PDIS, CWPDIS, discounting-aware WIS.

Per-robot rewards are r_t / N (reward="swarm") or the mission's credit (reward="credit"); N times
the estimated per-robot return predicts the score. Weights are handled in log space and rescaled
before exponentiation, so 2500-step products neither underflow nor overflow.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy.special import logsumexp

from estimators import seed as _seed  # noqa: F401  (the seed's estimators register first)
from estimators._core import (
    FloatArray,
    Neighbourhood,
    RunStats,
    decision_log_weights,
    discounted_returns,
    episode_weight_stats,
    register_estimator,
    run_mean,
    run_sum,
    safe_div,
    shift,
)


@register_estimator("ois", "ordinary IS over robot episodes: N * mean(rho_episode * G); unbiased per episode")
def ois(nb: Neighbourhood, opts: Mapping[str, Any]) -> list[RunStats]:
    G = nb.episode_return(opts["reward"])
    out = []
    for k in range(len(nb.targets)):
        lw = nb.episode_log_weight(k, opts["likelihood"])
        top = shift(lw)
        per_run = (np.exp(lw - top) * G).sum(axis=1)  # N * (1/N) sum_i rho G, per run

        def combine(c: FloatArray, per_run=per_run, top=top) -> FloatArray:
            return _rescale(run_mean(c, per_run), top)

        out.append(episode_weight_stats(combine, lw))
    return out


def _rescale(value: FloatArray, log_scale: float) -> FloatArray:
    """value * exp(log_scale), with 0 staying 0 when the scale overflows (ordinary IS can be inf)."""
    with np.errstate(over="ignore"):
        return np.where(value == 0, 0.0, value * np.exp(log_scale))


def _reward_steps(nb: Neighbourhood, reward: str) -> dict[str, Any]:
    """The steps Q at which some episode has a nonzero reward, and each step's prefix segment: step u
    counts towards query k when Q[k-1] < u <= Q[k], so cumulative segment sums give w_{0:Q[k]}."""
    def make() -> dict[str, Any]:
        r = nb.step_reward(reward)
        q = np.flatnonzero(np.any(r != 0, axis=(0, 1)))
        k = np.searchsorted(q, np.arange(nb.T), side="left")
        k = np.where(k < q.size, k, -1)
        episode = np.arange(nb.E * nb.N, dtype=np.int64).reshape(nb.E, nb.N, 1)
        rows = np.where(k >= 0, episode * max(q.size, 1) + k, -1)
        return {"q": q, "rows": np.broadcast_to(rows, nb.cell.shape), "r": r[..., q],
                "key": ("reward_steps", reward)}
    return nb.cached(("reward_steps", reward), make)


def _per_decision(nb: Neighbourhood, opts: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Per target, at the rewarded steps Q: shifts m_q, a[e,q] = sum_i w r and b[e,q] = sum_i w
    (w = w_{0:q}, or the window's weight, scaled by exp(-m_q)) and the ESS of w over all episodes."""
    rs = _reward_steps(nb, opts["reward"])
    q, r = rs["q"], rs["r"]
    K, n_ep, E, N = len(nb.targets), nb.E * nb.N, nb.E, nb.N
    out: list[dict[str, Any]] = []
    windowed = opts["window"] is not None and opts["window"] < nb.T
    if windowed or 3 * q.size > nb.T:  # windows, or rewards at most steps: per target, from every step
        for k in range(K):
            lw = decision_log_weights(nb.log_ratio(k, opts["likelihood"]), opts["window"])[..., q]
            out += _decision_stats(lw[None], r)
        return out
    rows = max(q.size, 1)
    chunk = max(1, int(4e6 // (n_ep * rows)))
    for lo in range(0, K, chunk):
        cols = slice(lo, min(K, lo + chunk))
        seg = nb.segment_log_sums(rs["rows"], n_ep * rows, opts["likelihood"], rs["key"], cols)
        lw = np.cumsum(seg.reshape(n_ep, rows, -1)[:, : q.size], axis=1)  # (episodes, Q, targets)
        lw = np.moveaxis(lw, 2, 0).reshape(cols.stop - cols.start, E, N, q.size)
        for j, k in enumerate(range(K)[cols]):
            if not nb.init_ok(k):
                lw[j] = -np.inf
        out += _decision_stats(lw, r)
    return out


def _decision_stats(lw: FloatArray, r: FloatArray) -> list[dict[str, Any]]:
    """From log weights (targets, runs, robots, Q) and rewards (runs, 1|robots, Q): the per-step sums."""
    out = []
    for x in lw:
        top = x.max(axis=(0, 1)) if x.size else np.zeros(x.shape[-1])
        top = np.where(np.isfinite(top), top, 0.0)
        w = np.exp(x - top)
        a = (w * r).sum(axis=1)
        b = w.sum(axis=1)
        square = np.einsum("enq,enq->q", w, w)
        out.append({"top": top, "a": a, "b": b, "ess_t": safe_div(b.sum(axis=0) ** 2, square)})
    return out


def _ess_summary(ess_t: FloatArray) -> tuple[float, dict[str, float]]:
    """ESS of per-decision weights: the mean over the rewarded steps, their minimum, the last one's."""
    if ess_t.size == 0:
        return 0.0, {"ess_min": 0.0, "ess_final": 0.0}
    return float(ess_t.mean()), {"ess_min": float(ess_t.min()), "ess_final": float(ess_t[-1])}


@register_estimator("pdis", "per-decision IS: N * (1/n) sum_i sum_t w_{0:t} r_t (option window=L)",
                    {"window": None}, needs_rewards=True)
def pdis(nb: Neighbourhood, opts: Mapping[str, Any]) -> list[RunStats]:
    out = []
    for pd in _per_decision(nb, opts):
        rewarded = np.any(pd["a"] != 0, axis=0)
        ref = float(pd["top"][rewarded].max()) if rewarded.any() else 0.0
        scale = np.exp(pd["top"][rewarded] - ref)  # <= 1: ref is the largest shift of a rewarded step
        per_run = pd["a"][:, rewarded] @ scale  # sum_i sum_t w r, on the scale exp(ref)

        def combine(c: FloatArray, per_run=per_run, ref=ref) -> FloatArray:
            return _rescale(run_mean(c, per_run), ref)

        value, extra = _ess_summary(pd["ess_t"])
        out.append(RunStats(combine, value, extra))
    return out


@register_estimator("cwpdis", "consistent weighted per-decision IS: N * sum_t sum_i w r / sum_i w "
                    "(option window=L)", {"window": None}, needs_rewards=True)
def cwpdis(nb: Neighbourhood, opts: Mapping[str, Any]) -> list[RunStats]:
    out = []
    for pd in _per_decision(nb, opts):

        def combine(c: FloatArray, a=pd["a"], b=pd["b"]) -> FloatArray:
            return nb.N * safe_div(run_sum(c, a), run_sum(c, b)).sum(axis=1)

        value, extra = _ess_summary(pd["ess_t"])
        out.append(RunStats(combine, value, extra))
    return out


# ---------------------------------------------------------------------------------------------
# Discounting-aware weighted IS (Sutton & Barto 2018, eqs. 5.9-5.10) inside D_WIS's per-state frame


def _dawis_records(nb: Neighbourhood, gamma: float, reward: str) -> dict[str, Any]:
    """Records at steps with r_t > 0 (all T steps), listed by time for the backward pass, and per
    (run, state) the mean discounted return of the clipped rewards, V_b(s) (the identity value of M_t)."""
    def make() -> dict[str, Any]:
        r = np.maximum(0.0, nb.step_reward(reward))  # (E, 1|N, T)
        g = discounted_returns(r, gamma)
        mask = np.broadcast_to(r > 0, (nb.E, nb.N, nb.T))
        e, i, t = np.nonzero(mask)
        state = nb.traces.state[e, i, t]
        group = e * nb.S + state
        count = np.bincount(group, minlength=nb.E * nb.S).astype(np.float64)
        gsum = np.bincount(group, weights=g[e, np.minimum(i, g.shape[1] - 1), t], minlength=nb.E * nb.S)
        order = np.argsort(t, kind="stable")
        return {"episode": (e * nb.N + i)[order], "bounds": np.searchsorted(t[order], np.arange(nb.T + 1)),
                "V": safe_div(gsum, count).reshape(nb.E, nb.S), "size": int(e.size),
                "r": np.broadcast_to(r, (nb.E, nb.N, nb.T)).reshape(nb.E * nb.N, nb.T)}
    return nb.cached(("dawis_records", gamma, reward), make)


def discounting_aware_sums(ratio: FloatArray, cells: Any, init_ok: FloatArray, r: FloatArray, gamma: float,
                           states: Any, n_states: int, episode: Any, bounds: Any,
                           ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Per target, episode and state: log sum M_t and log sum D_t over the records; per target and
    episode: log sum D_t^2. By the O(T) backward recursion, for K targets at once:
    D_T = 1, M_T = 0, D_t = rho_t ((1 - g) + g D_{t+1}), M_t = rho_t (r_t ((1 - g) + g D_{t+1}) + g M_{t+1}).

    `ratio` (K, cells) holds rho per cell, `cells` / `states` / `r` are (episodes, T), `init_ok` (K,)
    the initial-state factor; the records of step t are episode[bounds[t]:bounds[t + 1]]. D and M
    are kept as (d, m) * exp(lam) with a per-element scale renormalised whenever d leaves
    [1e-100, 1e100]; record sums accumulate linearly on the current scale and move to log space
    (logaddexp) only when a scale changes, so nothing overflows and the common path has no logs.
    """
    K, n_ep = ratio.shape[0], cells.shape[0]
    d, m = np.ones((K, n_ep)), np.zeros((K, n_ep))
    lam, inv = np.zeros((K, n_ep)), np.ones((K, n_ep))  # log scale and exp(-lam)
    lin_m, lin_d = np.zeros((K, n_ep, n_states)), np.zeros((K, n_ep, n_states))
    lin_q = np.zeros((K, n_ep))
    log_m = np.full((K, n_ep, n_states), -np.inf)
    log_d = np.full((K, n_ep, n_states), -np.inf)
    log_q = np.full((K, n_ep), -np.inf)

    def flush(sel: tuple[np.ndarray, np.ndarray]) -> None:
        with np.errstate(divide="ignore"):
            scale = lam[sel][:, None]
            log_m[sel] = np.logaddexp(log_m[sel], np.log(lin_m[sel]) + scale)
            log_d[sel] = np.logaddexp(log_d[sel], np.log(lin_d[sel]) + scale)
            log_q[sel] = np.logaddexp(log_q[sel], np.log(lin_q[sel]) + 2 * lam[sel])
        lin_m[sel], lin_d[sel], lin_q[sel] = 0.0, 0.0, 0.0

    for t in range(cells.shape[1] - 1, -1, -1):
        rho = np.take(ratio, cells[:, t], axis=1)
        if t == 0:
            rho = rho * init_ok[:, None]
        base = rho * ((1.0 - gamma) * inv + gamma * d)
        m = r[:, t] * base + gamma * rho * m
        d = base
        lo, hi = bounds[t], bounds[t + 1]
        if hi > lo:
            ep = episode[lo:hi]
            st = states[ep, t]
            lin_m[:, ep, st] += m[:, ep]
            dd = d[:, ep]
            lin_d[:, ep, st] += dd
            lin_q[:, ep] += dd * dd
        off = (d > 1e100) | ((d < 1e-100) & ((d > 0) | (np.abs(lam) > 200)))
        if off.any():
            sel = np.nonzero(off)
            flush(sel)
            f = np.where(d[sel] > 0, d[sel], 1.0)
            lam[sel] = np.where(d[sel] > 0, lam[sel] + np.log(f), 0.0)
            d[sel] /= f
            m[sel] /= f
            inv[sel] = np.exp(-lam[sel])
    flush(np.nonzero(np.ones((K, n_ep), bool)))
    return log_m, log_d, log_q


@register_estimator("dawis", "discounting-aware WIS (Sutton & Barto 5.10) in D_WIS's per-state frame",
                    {"gamma": 0.99}, needs_rewards=True)
def dawis(nb: Neighbourhood, opts: Mapping[str, Any]) -> list[RunStats]:
    """D_WIS with (rho g, rho) replaced by S&B's (M_t, D_t): WIS(s) = sum M / sum D over the records
    of state s, V_b(s) = mean discounted return, estimate = (1/|S|) sum_s F_bar WIS(s)/V_b(s)."""
    gamma = float(opts["gamma"])
    rec = _dawis_records(nb, gamma, opts["reward"])
    scores, S, E, N = nb.traces.scores, nb.S, nb.E, nb.N
    K = len(nb.targets)
    wis_es = np.zeros((K, E, S))
    ess_k = np.zeros(K)
    if rec["size"] and K:
        with np.errstate(divide="ignore"):
            ratio = np.exp(np.stack([nb.log_ratio_table(k, opts["likelihood"]) for k in range(K)]))
        init_ok = np.array([float(nb.init_ok(k)) for k in range(K)])
        log_m, log_d, log_q = discounting_aware_sums(
            ratio, nb.cell.reshape(E * N, nb.T), init_ok, rec["r"], gamma,
            nb.traces.state.reshape(E * N, nb.T), S, rec["episode"], rec["bounds"])
        sum_m = logsumexp(log_m.reshape(K, E, N, S), axis=2)
        sum_d = logsumexp(log_d.reshape(K, E, N, S), axis=2)
        with np.errstate(invalid="ignore"):
            wis_es = np.where(np.isfinite(sum_d), np.exp(sum_m - sum_d), 0.0)
        total = logsumexp(sum_d.reshape(K, -1), axis=1)
        with np.errstate(invalid="ignore"):
            ess_k = np.where(np.isfinite(total), np.exp(2 * total - logsumexp(log_q, axis=1)), 0.0)
    V = rec["V"]
    out = []
    for k in range(K):
        def combine(c: FloatArray, per_run=wis_es[k]) -> FloatArray:
            vb = run_mean(c, V)
            ratio = np.where(vb != 0, safe_div(run_mean(c, per_run), vb), 1.0)
            return run_mean(c, scores) * ratio.sum(axis=1) / S

        out.append(RunStats(combine, float(ess_k[k]), {"records": float(rec["size"])}))
    return out
