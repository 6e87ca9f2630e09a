"""The estimators of the seed documents (estimators.md section 2): naive, WIS, P_WIS, D_WIS, D_OIS, IRE.

Each robot's sequence is one episode (the seed's simplifying assumption). Every quantity is kept
per run so that the bootstrap can resample whole runs (see `estimators._core`). The seed code's
defects listed in estimators.md (shared mutable default, overwritten indirect-transition value,
unclipped probabilities, real xi) do not exist here: likelihoods come from `sim.fsm`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from estimators._core import (
    EstimatorError,
    FloatArray,
    Neighbourhood,
    RunStats,
    discounted_returns,
    episode_weight_stats,
    register_estimator,
    run_mean,
    run_sum,
    safe_div,
    shift,
)


@register_estimator("naive", "the behaviour's mean score F_bar: the prediction 'nothing changes'")
def naive(nb: Neighbourhood, opts: Mapping[str, Any]) -> list[RunStats]:
    scores = nb.traces.scores
    stats = RunStats(lambda c: run_mean(c, scores))
    return [stats for _ in nb.targets]


def _visits(nb: Neighbourhood) -> FloatArray:
    """Whether each robot visited each state, (runs, robots, states) as 0/1."""
    return (nb.state_steps > 0).astype(np.float64)


@register_estimator("wis", "Pagnozzi & Birattari's per-state weighted IS, one weight per robot episode",
                    {"states": "all"})
def wis(nb: Neighbourhood, opts: Mapping[str, Any]) -> list[RunStats]:
    """WIS(s) = sum_{episodes visiting s} rho G / sum_{all episodes} rho, pooled over runs;
    estimate = (1/|S|) sum_{s: v_b(s) != 0} F_bar WIS(s) / v_b(s), with |S| the behaviour's state
    count (states="all", the literal reading) or the number of visited states (states="visited")."""
    if opts["states"] not in ("all", "visited"):
        raise EstimatorError(f"states={opts['states']!r}: expected 'all' or 'visited'")
    G = nb.episode_return(opts["reward"])
    visited = _visits(nb)
    vb = np.einsum("en,ens->es", G, visited) / nb.N  # (robots that visited s / N) * F_e / N
    scores, S = nb.traces.scores, nb.S
    out = []
    for k in range(len(nb.targets)):
        lw = nb.episode_log_weight(k, opts["likelihood"])
        w = np.exp(lw - shift(lw))
        num = np.einsum("en,ens->es", w * G, visited)
        den = w.sum(axis=1)

        def combine(c: FloatArray, num=num, den=den) -> FloatArray:
            w_s = safe_div(run_sum(c, num), run_sum(c, den)[:, None])
            v = run_mean(c, vb)
            ratio = safe_div(w_s, v)  # 0 where v_b(s) = 0: those states are skipped
            n = S if opts["states"] == "all" else np.maximum((v != 0).sum(axis=1), 1)
            return run_mean(c, scores) * ratio.sum(axis=1) / n

        out.append(episode_weight_stats(combine, lw))
    return out


@register_estimator("pwis", "P_WIS: per-state WIS weighted by the time share k_s/T; N * sum_s P_WIS(s)")
def pwis(nb: Neighbourhood, opts: Mapping[str, Any]) -> list[RunStats]:
    """P_WIS(s) = sum_episodes rho (k_s / T) G / sum_episodes rho; estimate = N sum_s P_WIS(s).
    Since sum_s k_s = T this is the trajectory-wise self-normalised IS N sum rho G / sum rho."""
    G = nb.episode_return(opts["reward"])
    share = nb.state_steps / nb.T
    out = []
    for k in range(len(nb.targets)):
        lw = nb.episode_log_weight(k, opts["likelihood"])
        w = np.exp(lw - shift(lw))
        num = np.einsum("en,ens->es", w * G, share)
        den = w.sum(axis=1)

        def combine(c: FloatArray, num=num, den=den) -> FloatArray:
            return nb.N * safe_div(run_sum(c, num), run_sum(c, den)[:, None]).sum(axis=1)

        out.append(episode_weight_stats(combine, lw))
    return out


# ---------------------------------------------------------------------------------------------
# D_WIS / D_OIS (thesis Algorithm 1, eq. 3.4)


def _dwis_records(nb: Neighbourhood, gamma: float, reward: str) -> dict[str, Any]:
    """The records of D_WIS for the behaviour: steps t <= T-2 with r_t > 0, with their discounted return
    g_t = sum_{u=t}^{T-2} gamma^(u-t) max(0, r_u), sorted by (run, state) group.

    For the weights, the steps of an episode are cut into segments at its records: segment k runs
    from record k to the next one, so the future product from record k is the product of the
    segment sums k, k+1, ... (a reverse cumulative sum over at most K_max segments per episode).
    """
    def make() -> dict[str, Any]:
        T = nb.T
        r = np.maximum(0.0, nb.step_reward(reward))[..., : T - 1]  # (E, 1|N, T-1)
        g = discounted_returns(r, gamma)
        is_rec = np.zeros((nb.E, nb.N, T), dtype=bool)
        is_rec[..., : T - 1] = r > 0
        e, i, t = np.nonzero(is_rec)
        seg = np.cumsum(is_rec, axis=-1, dtype=np.int64) - 1  # segment of each step (-1: before any record)
        n_rec = seg[..., -1:] + 1
        k_max = max(int(n_rec.max()), 1)
        seg = np.where(seg >= 0, n_rec - 1 - seg, -1)  # numbered from the episode's end: forward cumsums
        episode = np.arange(nb.E * nb.N, dtype=np.int64).reshape(nb.E, nb.N, 1)
        rows = np.where(seg >= 0, episode * k_max + seg, -1)
        rows[..., T - 1] = -1  # the last step is outside every D_WIS product
        rec_g = g[e, np.minimum(i, g.shape[1] - 1), t]
        group = e * nb.S + nb.traces.state[e, i, t]
        order = np.argsort(group, kind="stable")
        rec_row = ((e * nb.N + i) * k_max + seg[e, i, t])[order]
        rec_g, group, rec_t = rec_g[order], group[order], t[order]
        starts = np.flatnonzero(np.r_[True, group[1:] != group[:-1]]) if group.size else np.zeros(0, int)
        groups = group[starts]
        count = np.diff(np.r_[starts, group.size]).astype(np.float64)
        V = np.zeros(nb.E * nb.S)
        if group.size:
            V[groups] = np.add.reduceat(rec_g, starts) / count
        return {"key": ("dwis_rows", reward), "rows": rows, "k_max": k_max, "rec_row": rec_row, "returns": g,
                "rec_t": rec_t, "g": rec_g, "starts": starts, "groups": groups, "count": count,
                "sizes": np.diff(np.r_[starts, group.size]), "V": V.reshape(nb.E, nb.S)}
    return nb.cached(("dwis_records", gamma, reward), make)


def _record_log_weights(nb: Neighbourhood, rec: dict[str, Any], model: str, columns: slice) -> FloatArray:
    """log of the per-decision product from each record to step T-2, for the targets in `columns`."""
    n_ep, k_max = nb.E * nb.N, rec["k_max"]
    seg = nb.segment_log_sums(rec["rows"], n_ep * k_max, model, rec["key"], columns)
    future = np.cumsum(seg.reshape(n_ep, k_max, -1), axis=1)  # segments run from the episode's end
    lw = future.reshape(n_ep * k_max, -1)[rec["rec_row"]]
    first = rec["rec_t"] == 0
    if first.any():  # a record at t = 0 includes the initial-state factor
        bad = [j for j, k in enumerate(range(len(nb.targets))[columns]) if not nb.init_ok(k)]
        lw[np.ix_(first, bad)] = -np.inf
    return lw


def _record_forward_weights(nb: Neighbourhood, rec: dict[str, Any], model: str, columns: slice, window: int | None,
                            impossible: str, gamma: float) -> tuple[FloatArray, FloatArray]:
    """Per record and target in `columns`: the log of its ratios' product over decisions t .. end-1, end =
    min(t + window, T-1), and the value it carries.

    impossible="drop" (the reference): a decision the target cannot take zeroes the product, and the record
    drops out of the weighted mean; its value is its return g_t. "lower": the product stops before the
    record's first impossible decision u, and the record carries the discounted return collected before u.
    Rewards being >= 0, that is a lower bound on its return under the target, where "drop" would let the
    records that never met the change speak for the ones that did.
    """
    T, k_max, N = nb.T, rec["k_max"], nb.N
    episode, t = rec["rec_row"] // k_max, rec["rec_t"]
    end = np.minimum(t + (T if window is None else window), T - 1)
    g = rec["returns"]  # (runs, 1 | robots, T-1)
    g_rows = g.reshape(-1, T - 1)
    g_row = (episode // N) * g.shape[1] + np.minimum(episode % N, g.shape[1] - 1)
    steps = np.arange(T)
    ks = range(len(nb.targets))[columns]
    lw, values = np.empty((t.size, len(ks))), np.empty((t.size, len(ks)))
    for j, k in enumerate(ks):
        logr = nb.log_ratio(k, model).reshape(-1, T)  # the initial-state factor sits at t = 0, as in the full product
        logr[:, T - 1] = 0.0  # the last step is outside every D_WIS product
        zero = np.isneginf(logr)
        csum = np.zeros((logr.shape[0], T + 1))
        np.cumsum(np.where(zero, 0.0, logr), axis=1, out=csum[:, 1:])
        if impossible == "lower":
            first_zero = np.minimum.accumulate(np.where(zero, steps, T)[:, ::-1], axis=1)[:, ::-1]
            stop = np.minimum(end, first_zero[episode, t])
            lw[:, j] = csum[episode, stop] - csum[episode, t]
            after = np.where(stop < T - 1, g_rows[g_row, np.minimum(stop, T - 2)], 0.0)
            values[:, j] = g_rows[g_row, t] - gamma ** (stop - t) * after
        else:
            zeros = np.zeros((logr.shape[0], T + 1), dtype=np.int32)
            np.cumsum(zero, axis=1, out=zeros[:, 1:])
            hit = zeros[episode, end] > zeros[episode, t]
            lw[:, j] = np.where(hit, -np.inf, csum[episode, end] - csum[episode, t])
            values[:, j] = rec["g"]
    return lw, values


def _group_sums(lw: FloatArray, values: FloatArray, rec: dict[str, Any]) -> tuple[FloatArray, ...]:
    """Per (run, state) group and target (columns of lw): sum w g and sum w with w = exp(lw - scale),
    each group's log scale, and per target the ESS of all the records' weights pooled.

    One shift per target when the log weights span less than 600 (no group can underflow then),
    else each group is rescaled by its own largest log weight.
    """
    starts = rec["starts"]
    best = lw.max(axis=0)
    best0 = np.where(np.isfinite(best), best, 0.0)
    low = np.where(np.isneginf(lw), np.inf, lw).min(axis=0)
    if np.all(~np.isfinite(best) | (best - low < 600)):
        w = np.exp(lw - best0)
        scale = np.broadcast_to(best0, (starts.size, lw.shape[1]))  # groups of zeros have sums 0
    else:
        top = np.maximum.reduceat(lw, starts, axis=0)
        w = np.exp(lw - np.repeat(np.where(np.isfinite(top), top, 0.0), rec["sizes"], axis=0))
        scale = top
    sum_wg = np.add.reduceat(w * (values if values.ndim == 2 else values[:, None]), starts, axis=0)
    sum_w = np.add.reduceat(w, starts, axis=0)
    sum_w2 = np.add.reduceat(np.square(w, out=w), starts, axis=0)
    with np.errstate(invalid="ignore"):
        rel = np.exp(np.where(np.isfinite(scale), scale - best0, -np.inf))
    total, square = (rel * sum_w).sum(axis=0), (rel * rel * sum_w2).sum(axis=0)
    ess_k = np.where(np.isfinite(best), safe_div(total * total, square), 0.0)
    return sum_wg, sum_w, scale, ess_k


def _time_strata(nb: Neighbourhood, rec: dict[str, Any], gamma: float, reward: str, strata: int) -> dict[str, Any]:
    """D_WIS's records regrouped by (run, state, time bin), bin = t * strata // (T - 1): the order that sorts
    them so, the fine groups' starts and sizes, and the starts of the (run, state) groups among the fine ones
    (every (run, state) group of `rec` holds at least one record, so they come in `rec`'s order)."""
    def make() -> dict[str, Any]:
        coarse = np.repeat(np.arange(rec["starts"].size), rec["sizes"])
        key = coarse * strata + rec["rec_t"] * strata // (nb.T - 1)
        order = np.argsort(key, kind="stable")
        key = key[order]
        starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]]) if key.size else np.zeros(0, int)
        fine_coarse = key[starts] // strata
        return {"order": order, "starts": starts, "sizes": np.diff(np.r_[starts, key.size]),
                "coarse_starts": np.flatnonzero(np.r_[True, fine_coarse[1:] != fine_coarse[:-1]])}
    return nb.cached(("dwis_strata", gamma, reward, strata), make)


def _stratified_wis(lw: FloatArray, values: FloatArray, rec: dict[str, Any],
                    fine: dict[str, Any]) -> tuple[FloatArray, FloatArray]:
    """Per (run, state) group and target: the mean over its time bins, each weighted by its record count, of
    the bin's self-normalised sum w g / sum w (0 where the bin's weights are all 0, as D_WIS's groups); and
    per target the ESS of all the records' weights pooled."""
    o = fine["order"]
    sum_wg, sum_w, _, ess_k = _group_sums(lw[o], values[o], fine)
    per_bin = safe_div(sum_wg, sum_w) * fine["sizes"][:, None]
    return np.add.reduceat(per_bin, fine["coarse_starts"], axis=0) / rec["count"][:, None], ess_k


def _dwis_like(nb: Neighbourhood, opts: Mapping[str, Any], ordinary: bool, by_records: bool = False) -> list[RunStats]:
    """D_WIS / D_OIS: the score times the mean over states of (target value / behaviour value); with
    `by_records`, each state's ratio weighted by its share of the records instead of 1/S."""
    rec = _dwis_records(nb, float(opts["gamma"]), opts["reward"])
    scores, S, E, K = nb.traces.scores, nb.S, nb.E, len(nb.targets)
    V = rec["V"]
    records = np.zeros(E * S)
    records[rec["groups"]] = rec["count"]
    records = records.reshape(E, S)
    wis_es = np.zeros((K, E * S))
    ess_k = np.zeros(K)
    window, impossible, strata = opts.get("window"), opts.get("impossible", "drop"), opts.get("strata") or 1
    fine = _time_strata(nb, rec, float(opts["gamma"]), opts["reward"], strata) if strata > 1 else None
    forward = impossible == "lower" or (window is not None and window < nb.T - 1)  # per record, not per segment
    rows = rec["g"].size if forward else E * nb.N * rec["k_max"]
    chunk = max(1, int(4e6 // max(1, rows)))  # bound the (records or segments x targets) array
    if rec["g"].size:
        for lo in range(0, K, chunk):
            cols = slice(lo, min(K, lo + chunk))
            if forward:
                lw, values = _record_forward_weights(nb, rec, opts["likelihood"], cols, window, impossible,
                                                     float(opts["gamma"]))
            else:
                lw, values = _record_log_weights(nb, rec, opts["likelihood"], cols), rec["g"]
            if fine is not None:
                wis, ess_k[cols] = _stratified_wis(lw, values, rec, fine)
                wis_es[cols][:, rec["groups"]] = wis.T
                continue
            sum_wg, sum_w, top, ess_k[cols] = _group_sums(lw, values, rec)
            if ordinary:  # sum rho g / record count: bring every group to one scale
                best = top.max(axis=0, initial=-np.inf)
                with np.errstate(over="ignore", invalid="ignore"):
                    rel = np.exp(np.where(np.isfinite(top), top - np.where(np.isfinite(best), best, 0.0), -np.inf))
                    scaled = rel * sum_wg / rec["count"][:, None]
                    values = np.where(np.isfinite(best) & (scaled != 0), scaled * np.exp(best), 0.0)
                wis_es[cols][:, rec["groups"]] = values.T
            else:
                wis_es[cols][:, rec["groups"]] = safe_div(sum_wg, sum_w).T
    out = []
    for k in range(K):
        per_run = wis_es[k].reshape(E, S)

        def combine(c: FloatArray, per_run=per_run) -> FloatArray:
            vb = run_mean(c, V)
            ratio = np.where(vb != 0, safe_div(run_mean(c, per_run), vb), 1.0)
            if not by_records:
                return run_mean(c, scores) * ratio.sum(axis=1) / S
            n = run_sum(c, records)
            total = n.sum(axis=1, keepdims=True)
            share = np.where(total > 0, safe_div(n, total), 1.0 / S)  # no record at all: every ratio is 1
            return run_mean(c, scores) * (share * ratio).sum(axis=1)

        out.append(RunStats(combine, float(ess_k[k]), {"records": float(rec["g"].size)}))
    return out


@register_estimator("dwis", "D_WIS (thesis Alg. 1): per-state discounted returns, per-decision weights, WIS "
                    "(option window=L: each record weighted by its next L decisions only, not all to the episode's "
                    "end; impossible='lower': a record the target cannot follow keeps the return it collected "
                    "before the impossible decision, instead of dropping out; strata=B: each state's records "
                    "self-normalised within B equal time bins, then averaged with the base's record counts, so "
                    "that weights cannot move a state's mean to records of another time)",
                    {"gamma": 0.99, "window": None, "impossible": "drop", "strata": None}, needs_rewards=True)
def dwis(nb: Neighbourhood, opts: Mapping[str, Any]) -> list[RunStats]:
    return _dwis_like(nb, opts, ordinary=False)


@register_estimator("rdwis", "D_WIS with each state's value ratio weighted by the state's share of the records "
                    "(rewarded steps), not 1/S: a rarely rewarded state's noisy ratio no longer counts as much as "
                    "the state where the rewards are", {"gamma": 0.99}, needs_rewards=True)
def rdwis(nb: Neighbourhood, opts: Mapping[str, Any]) -> list[RunStats]:
    return _dwis_like(nb, opts, ordinary=False, by_records=True)


@register_estimator("dois", "D_OIS: D_WIS with the weight sum replaced by the record count (ordinary IS)",
                    {"gamma": 0.99}, needs_rewards=True)
def dois(nb: Neighbourhood, opts: Mapping[str, Any]) -> list[RunStats]:
    return _dwis_like(nb, opts, ordinary=True)


# ---------------------------------------------------------------------------------------------
# IRE (thesis Algorithm 2): intermediate reward estimation, for state removal


def _ire_reference(nb: Neighbourhood, gamma: float, reward: str) -> dict[str, Any]:
    """Per step: the credit it gets from the rewarded step ending its segment (r gamma^distance), the
    segment bounds, and per run and state the visits and the reference value credit / visits."""
    def make() -> dict[str, Any]:
        T = nb.T
        r = nb.step_reward(reward)
        rewarded = r > 0
        steps = np.arange(T)
        nxt = np.minimum.accumulate(np.where(rewarded, steps, T)[..., ::-1], axis=-1)[..., ::-1]
        prev = np.maximum.accumulate(np.where(rewarded, steps, -1), axis=-1)
        prev = np.concatenate([np.full(prev.shape[:-1] + (1,), -1), prev[..., :-1]], axis=-1)
        end = np.minimum(nxt, T - 1)
        credit = np.where(nxt < T, np.take_along_axis(r, end, axis=-1) * gamma ** (end - steps), 0.0)
        state = nb.traces.state
        flat = (np.arange(nb.E)[:, None, None] * nb.S + state).ravel()
        visits = np.bincount(flat, minlength=nb.E * nb.S).reshape(nb.E, nb.S).astype(np.float64)
        full = np.broadcast_to(credit, state.shape)
        ref = np.bincount(flat, weights=full.ravel(), minlength=nb.E * nb.S).reshape(nb.E, nb.S)
        return {"credit": full, "start": prev + 1, "end": end, "valid": nxt < T, "flat": flat,
                "visits": visits, "ref": safe_div(ref, visits)}
    return nb.cached(("ire", gamma, reward), make)


@register_estimator("ire", "IRE (thesis Alg. 2): discounted credit of segments without removed states",
                    {"gamma": 0.98}, needs_rewards=True)
def ire(nb: Neighbourhood, opts: Mapping[str, Any]) -> list[RunStats]:
    ref = _ire_reference(nb, float(opts["gamma"]), opts["reward"])
    scores, E, S = nb.traces.scores, nb.E, nb.S
    visits = ref["visits"]
    out = []
    for target in nb.targets:
        est = ref["ref"]
        if target.removed.any():
            removed = target.removed[nb.traces.state]  # (E, N, T)
            cum = np.concatenate([np.zeros(removed.shape[:-1] + (1,), np.int32),
                                  np.cumsum(removed, axis=-1, dtype=np.int32)], axis=-1)
            end = np.broadcast_to(ref["end"], removed.shape)
            start = np.broadcast_to(ref["start"], removed.shape)
            bad = np.take_along_axis(cum, end + 1, axis=-1) - np.take_along_axis(cum, start, axis=-1) > 0
            credit = np.where(bad, 0.0, ref["credit"])
            est = safe_div(np.bincount(ref["flat"], weights=credit.ravel(), minlength=E * S).reshape(E, S),
                           visits)

        def combine(c: FloatArray, est=est) -> FloatArray:
            v = run_sum(c, visits)
            w_s = v / v.sum(axis=1, keepdims=True)
            ratio = safe_div(run_mean(c, est), run_mean(c, ref["ref"]))  # 0 where ref(s) = 0
            return run_mean(c, scores) * (w_s * ratio).sum(axis=1)

        out.append(RunStats(combine, None))
    return out
