"""Marginalised importance sampling (`mis`, after Xie, Ma & Wang 2019): reweight transitions, not episodes.

Abstract state of a robot at step t: z_t = (FSM state, entry flag, ground class, min(n, k_clip)).
Per time bucket beta, the target's transition model on z is the behaviour's empirical one with each
observed transition z_t -> z_{t+1} weighted by that step's exact ratio rho_t (the target's decision
s_{t+1} is the only thing that changes; the environment's answer x_{t+1} is kept):

    P_beta(z' | z) = sum rho 1(z -> z') / sum rho 1(z),  over the steps t of bucket beta,

backed off to all buckets pooled with one pseudo-step (`BUCKET_PRIOR`). The target's distribution
of z then follows d_{t+1} = d_t P_beta(t), from the empirical initial environment states in the
target's initial state, and the per-robot value is r_0 + sum_{t=0}^{T-2} sum_z d_a(t)(z) psi_beta(t)(z),
psi(z) = E[omega_t r_{t+1} | z_a(t) = z] with a(t) = max(t - tail, 0) and omega_t the product of the
exact ratios of the `tail` decisions a(t)..t-1 (tail = 0: psi = E[r_{t+1} | z_t], no weight; r_{t+1}
is caused by the module run at t, before the decision at t matters). Single-step ratios never
multiply over the episode, so the estimate survives targets far from the behaviour.

`baseline=True` (default) predicts F_bar + N (V_target - V_behaviour), V_behaviour being the same
computation with rho = 1: the abstraction's error common to both cancels, and the identity target
gives F_bar exactly. `baseline=False` is the plain N V_target.

Behaviour-module changes are invisible here (as for every IS estimator): `extra` counts them.
"""

from __future__ import annotations

from collections.abc import Mapping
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
    safe_div,
)
from estimators._envmodel import module_key
from estimators.model_based import OBJECTIVES, final_objective, memo

BUCKET_PRIOR = 1.0  # pseudo-steps pulling a bucket's transition row (and reward cell) to all buckets pooled
CHAIN_BYTES = 64e6  # memory for the stored distributions and values of one chunk of targets (bootstrap)
MIS_OPTIONS: dict[str, Any] = {"reward": "auto", "k_clip": 5, "buckets": 10, "tail": 0, "baseline": True,
                               "objective": "auto"}


def _check(opts: Mapping[str, Any]) -> None:
    for name, low in (("k_clip", 0), ("buckets", 1), ("tail", 0)):
        v = opts[name]
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < low:
            raise EstimatorError(f"{name}={v!r}: expected an integer >= {low}")
    if not isinstance(opts["baseline"], bool | np.bool_):
        raise EstimatorError(f"baseline={opts['baseline']!r}: expected True or False")
    if opts["objective"] not in OBJECTIVES:
        raise EstimatorError(f"objective={opts['objective']!r}: expected one of {', '.join(OBJECTIVES)}")


@dataclass(frozen=True)
class _Steps:
    """Per-behaviour indexing of every step: z (runs, robots, steps), Z, the bucket of each transition
    t = 0..T-2, the transition and anchor rows, and the initial environment part of z."""

    z: np.ndarray
    Z: int
    n_buckets: int
    bucket: np.ndarray  # (T-1,)
    pair: np.ndarray  # (E, N, T-1): (bucket * Z + z_t) * Z + z_{t+1}
    row: np.ndarray  # (E, N, T-1): bucket * Z + z_t
    env0: np.ndarray  # (E, N): z_0 without its state part
    per_state: int  # z values per FSM state (2 entry flags x 3 grounds x (k_clip + 1))


def _steps(nb: Neighbourhood, k_clip: int, buckets: int) -> _Steps:
    def make() -> _Steps:
        tr = nb.traces
        nc = k_clip + 1
        env = tr.ground.astype(np.int64) * nc + np.minimum(tr.neighbours, k_clip)
        z = ((tr.state.astype(np.int64) * 2 + (~tr.checked)) * 3 * nc) + env
        Z = nb.S * 2 * 3 * nc
        n_b = max(1, min(buckets, nb.T - 1))
        bucket = (np.arange(nb.T - 1) * n_b) // max(nb.T - 1, 1)
        row = bucket * Z + z[..., :-1]
        return _Steps(z, Z, n_b, bucket, row * Z + z[..., 1:], row, env[..., 0], 2 * 3 * nc)
    return nb.cached(("mis_steps", k_clip, buckets), make)


def _smooth(A: FloatArray, D: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Rows per bucket (n_b, Z, Z) pulled to the pooled rows: (A + a P_all) / (D + a); and P_all."""
    P_all = safe_div(A.sum(axis=0), D.sum(axis=0)[:, None])
    return (A + BUCKET_PRIOR * P_all) / (D + BUCKET_PRIOR)[..., None], P_all


def _smooth_rate(num: FloatArray, den: FloatArray) -> tuple[FloatArray, FloatArray]:
    psi_all = safe_div(num.sum(axis=0), den.sum(axis=0))
    return (num + BUCKET_PRIOR * psi_all) / (den + BUCKET_PRIOR), psi_all


@dataclass(frozen=True)
class _Fit:
    """One chain's fitted quantities (for one set of run weights): rows P (n_b, Z, Z) from sums A, D;
    reward cells psi (n_b, Z) from num, den; initial distribution d0 (Z,); mean r_0."""

    A: FloatArray
    D: FloatArray
    P: FloatArray
    P_all: FloatArray
    num: FloatArray
    den: FloatArray
    psi: FloatArray
    psi_all: FloatArray
    d0: FloatArray
    r0: float


def _fit(st: _Steps, w_step: FloatArray, w_tail: FloatArray, r_next: FloatArray, anchor_row: np.ndarray,
         d0_index: np.ndarray, w_robot: FloatArray, r0: FloatArray) -> _Fit:
    """Weighted sums -> smoothed rows and reward cells. `w_step` (E, N, T-1) weighs the transitions
    (run weight x rho), `w_tail` the reward records (run weight x omega) at `anchor_row`."""
    nbZ = st.n_buckets * st.Z
    A = np.bincount(st.pair.ravel(), weights=w_step.ravel(), minlength=nbZ * st.Z).reshape(st.n_buckets, st.Z, st.Z)
    D = A.sum(axis=-1)
    P, P_all = _smooth(A, D)
    num = np.bincount(anchor_row.ravel(), weights=(w_tail * r_next).ravel(), minlength=nbZ).reshape(st.n_buckets, -1)
    den = np.bincount(anchor_row.ravel(), weights=w_tail.ravel(), minlength=nbZ).reshape(st.n_buckets, -1)
    psi, psi_all = _smooth_rate(num, den)
    d0 = np.bincount(d0_index.ravel(), weights=w_robot.ravel(), minlength=st.Z) / w_robot.sum()
    return _Fit(A, D, P, P_all, num, den, psi, psi_all, d0, float((w_robot * r0).sum() / w_robot.sum()))


def _counted(T: int, final: bool) -> FloatArray:
    """Which reward records r_{t+1}, t = 0..T-2, enter the value: all, or (a final level) the last one."""
    w = np.ones(max(T - 1, 0))
    if final and w.size:
        w[:-1] = 0.0
    return w


def _gain(f: _Fit, st: _Steps, T: int, tail: int, counted: FloatArray) -> FloatArray:
    """g_s(z): the reward weight of d_s(z) in the value, s = 0..T-2 (anchor a(t) = max(t - tail, 0))."""
    g = np.zeros((max(T - 1, 0), st.Z))
    t = np.arange(T - 1)
    np.add.at(g, np.maximum(t - tail, 0), f.psi[st.bucket] * counted[:, None])
    return g


def _values(f: _Fit, g: FloatArray, st: _Steps, keep: bool = False) -> tuple[float, FloatArray | None]:
    """Per-robot value r_0 + sum_s <d_s, g_s> by the backward recursion lam_s = g_s + P lam_{s+1}."""
    n = g.shape[0]
    lam = np.zeros(st.Z)
    stored = np.zeros((n, st.Z)) if keep else None
    for s in range(n - 1, -1, -1):
        lam = g[s] + (f.P[st.bucket[s]] @ lam if s < n - 1 else 0.0)
        if stored is not None:
            stored[s] = lam
    return f.r0 + float(f.d0 @ lam) if n else f.r0, stored


def _forward(f: _Fit, st: _Steps, n: int) -> FloatArray:
    d = np.zeros((n, st.Z))
    if n:
        d[0] = f.d0
    for s in range(n - 1):
        d[s + 1] = d[s] @ f.P[st.bucket[s]]
    return d


class _Target:
    """One target's per-step inputs to the chain fit: decision ratios, tail weights, initial states.

    Built when needed and dropped after (at 30 runs x 20 robots x 2500 steps each array is 12 MB).
    `k=None` is the behaviour itself (rho = 1).
    """

    def __init__(self, nb: Neighbourhood, st: _Steps, k: int | None, opts: Mapping[str, Any],
                 anchor_row: np.ndarray) -> None:
        T, tail = nb.T, int(opts["tail"])
        self.anchor_row = anchor_row
        self.omega: FloatArray | float = 1.0
        if k is None:
            self.rho: FloatArray | float = 1.0
            start_state: int | None = 0
        else:
            logr = np.take(nb.log_ratio_table(k, opts["likelihood"]), nb.cell)  # no initial-state factor
            with np.errstate(under="ignore"):
                self.rho = np.exp(logr[..., :-1])
            if tail > 0 and T > 2:
                log_tail = np.zeros(logr[..., :-1].shape)
                log_tail[..., 1:] = decision_log_weights(logr[..., :-1], tail)[..., :-1]  # decisions a(t)..t-1
                top = log_tail.max()
                with np.errstate(under="ignore"):
                    self.omega = np.exp(log_tail - (top if np.isfinite(top) else 0.0))  # psi is scale-free
            pre = np.flatnonzero(nb.targets[k].state_map == 0)
            start_state = int(pre[0]) if pre.size else None
        self.supported = start_state is not None
        # z at t = 0 in the target's initial state (a behaviour state), entry step, the robot's own x_0
        self.d0_index = ((start_state or 0) * 2 + 1) * (st.per_state // 2) + st.env0


def _anchor_rows(nb: Neighbourhood, st: _Steps, tail: int) -> np.ndarray:
    """Row (bucket of t, z_a(t)) of the reward record r_{t+1}, t = 0..T-2; a(t) = max(t - tail, 0)."""
    if tail == 0:
        return st.row
    t = np.arange(nb.T - 1)
    return st.bucket * st.Z + st.z[..., np.maximum(t - tail, 0)]


def _chain(st: _Steps, tgt: _Target, run_w: FloatArray, r_next: FloatArray, r0: FloatArray) -> _Fit:
    """The target's chain fitted with run weights `run_w` (E,)."""
    w_run = np.broadcast_to(run_w[:, None, None], st.row.shape)
    w_robot = np.broadcast_to(run_w[:, None], st.env0.shape)
    f = _fit(st, w_run * tgt.rho, w_run * tgt.omega, r_next, tgt.anchor_row, tgt.d0_index, w_robot, r0)
    if not tgt.supported:
        f = _Fit(f.A, f.D, f.P, f.P_all, f.num, f.den, f.psi, f.psi_all, np.zeros_like(f.d0), f.r0)
    return f


def _influence(nb: Neighbourhood, st: _Steps, tgt: _Target, f: _Fit, lam: FloatArray, d: FloatArray,
               tail: int, r_next: FloatArray, r0: FloatArray, counted: FloatArray) -> FloatArray:
    """d (per-robot value) / d (run weight e) at all weights 1, per run (E,): the influence function.

    Chain rule through d_0, the smoothed rows P (via the adjoint: dV/dP_beta = sum_{s in beta}
    d_s lam_{s+1}^T) and the smoothed reward cells psi (dV/dpsi_beta(z) = expected visits).
    """
    E, T = nb.E, nb.T
    n = max(T - 1, 0)
    n_b, Z = st.n_buckets, st.Z
    Gam = np.zeros((n_b, Z, Z))
    for b in range(n_b):
        s = np.flatnonzero(st.bucket[: n - 1] == b)
        if s.size:
            Gam[b] = d[s].T @ lam[s + 1]
    k_b = BUCKET_PRIOR / (f.D + BUCKET_PRIOR)
    D_all = f.D.sum(axis=0)
    G_all = (Gam * k_b[..., None]).sum(axis=0)
    dA_all = safe_div(G_all, D_all[:, None])
    dD_all = -safe_div((G_all * f.P_all).sum(axis=1), D_all)
    dA = Gam / (f.D + BUCKET_PRIOR)[..., None] + dA_all[None]
    dD = -(Gam * f.P).sum(axis=-1) / (f.D + BUCKET_PRIOR) + dD_all[None]
    per_step = (dA.ravel()[st.pair] + dD.ravel()[st.row]) * tgt.rho
    # reward cells: O_beta(z) = sum_{t in beta} d_a(t)(z)
    t = np.arange(n)
    O = np.zeros((n_b, Z))
    np.add.at(O, st.bucket, d[np.maximum(t - tail, 0)] * counted[:, None])
    den_all = f.den.sum(axis=0)
    kr = O / (f.den + BUCKET_PRIOR)
    via_all = (kr * BUCKET_PRIOR).sum(axis=0)
    dnum = kr + safe_div(via_all, den_all)[None]
    dden = -kr * f.psi - safe_div(via_all * f.psi_all, den_all)[None]
    per_step = per_step + tgt.omega * (r_next * dnum.ravel()[tgt.anchor_row] + dden.ravel()[tgt.anchor_row])
    infl = per_step.sum(axis=(1, 2))
    n_robots = E * nb.N
    v_start = lam[0] @ f.d0 if n else 0.0
    start = (lam[0][tgt.d0_index] - v_start) if (n and tgt.supported) else np.zeros(st.env0.shape)
    infl = infl + (start + (r0 - f.r0)).sum(axis=1) / n_robots
    return infl


@register_estimator("mis", "marginalised IS: the target's distribution of z = (state, entry, ground, min(n, "
                    "k_clip)) by reweighted transitions per time bucket (options k_clip, buckets, tail, baseline)",
                    MIS_OPTIONS, needs_rewards=True)
def mis(nb: Neighbourhood, opts: Mapping[str, Any]) -> list[RunStats]:
    _check(opts)
    st = _steps(nb, int(opts["k_clip"]), int(opts["buckets"]))
    tail, N, E, T, K = int(opts["tail"]), nb.N, nb.E, nb.T, len(nb.targets)
    final = final_objective(nb, opts)
    r = np.broadcast_to(nb.step_reward(opts["reward"]), (E, N, T))
    if final:  # the score is the final level: psi(z) = E[level_{t+1} | z_a(t)], counted at the last step
        r = np.cumsum(r, axis=-1)
    r_next = r[..., 1:]
    r0 = r[..., 0] * (0.0 if final and T > 1 else 1.0)
    counted = _counted(T, final)
    scores = nb.traces.scores
    anchor = _anchor_rows(nb, st, tail)
    baseline = bool(opts["baseline"])

    def target(k: int | None) -> _Target:
        return _Target(nb, st, k, opts, anchor)

    def value(tgt: _Target, run_w: FloatArray) -> float:
        f = _chain(st, tgt, run_w, r_next, r0)
        return _values(f, _gain(f, st, T, tail, counted), st)[0]

    @memo
    def values(c: FloatArray) -> FloatArray:
        out = np.empty((c.shape[0], K))
        for b, row in enumerate(c):
            ref = value(target(None), row) if baseline else 0.0
            naive = float(row @ scores / row.sum())
            for k in range(K):
                v = value(target(k), row)
                out[b, k] = naive + N * (v - ref) if baseline else N * v
        return out

    @memo
    def first_order(c: FloatArray) -> FloatArray:
        ones = np.ones(E)

        def infl(tgt: _Target) -> FloatArray:
            f = _chain(st, tgt, ones, r_next, r0)
            g = _gain(f, st, T, tail, counted)
            _, lam = _values(f, g, st, keep=True)
            return _influence(nb, st, tgt, f, lam, _forward(f, st, g.shape[0]), tail, r_next, r0, counted)

        point = values(np.ones((1, E)))[0]
        grads = np.zeros((K, E))
        g_ref = infl(target(None)) if baseline else 0.0
        naive_infl = (scores - scores.mean()) / E
        for k in range(K):
            gk = infl(target(k))
            grads[k] = naive_infl + N * (gk - g_ref) if baseline else N * gk
        return point[None, :] + (c - 1.0) @ grads.T

    out = []
    n_checked = np.count_nonzero(nb.traces.checked[..., :-1])
    own = [module_key(s) for s in nb.behaviour.states]
    for k in range(K):
        t, tgt = nb.targets[k], target(k)
        rho = np.broadcast_to(tgt.rho, st.row.shape)[nb.traces.checked[..., :-1]]
        ess = float(rho.sum() ** 2 / np.dot(rho, rho)) if rho.size and rho.any() else 0.0
        changed = sum(1 for s, m in enumerate(t.state_map) if m >= 0 and module_key(t.fsm.states[m]) != own[s])
        extra = {"ess_fraction_of_steps": ess / max(n_checked, 1), "unsupported_start": float(not tgt.supported),
                 "changed_module_states": float(changed), "final_level": float(final)}
        out.append(RunStats(lambda c, k=k: values(c)[:, k], ess, extra, lambda c, k=k: first_order(c)[:, k]))
    return out
