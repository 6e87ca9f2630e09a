"""The environment model behind `model`, `dr` and `wdr`: how the world answers each behaviour module.

A robot's *environment state* x is what its conditions read, (ground class, neighbour count), plus
optionally a memory bit (the last non-gray floor seen was black: in foraging, "probably carrying") and
optionally one age class: the *entry age* (`entry_age` edges: the steps since the robot entered its
state; AutoMoDe resets a module on entry, e.g. exploration's turn, so the world's answer depends on how
long the module has run, and an entry, the target FSM's doing, resets it: `Chains.reset`) or the
*landmark age* (`age` edges: the steps since the robot last stood on a non-gray floor, a stand-in for
the position the traces do not hold; it failed its test, benchmarks/analyses/model_age.py).
From the behaviour's traces we learn, per behaviour module m (behaviour code and the parameter the
simulator uses), P(x_{t+1} | m run at t, x_t) and the reward rate R(m, x_t) = E[r_{t+1} | m, x_t]:
in our simulator and in ARGoS the wheel command chosen at step t moves the robot before the sensing
(and the objective update) of step t+1, so the module of the state at t drives x_{t+1} and r_{t+1}.
The target FSM's exact transition table is then propagated through this model (`backward`,
`forward_gradients`), with AutoMoDe's entry-step rule (a state just entered checks nothing).

The first `warmup` steps get a model of their own, one per step t, backed off along (t, m, x) ->
(t, all modules, x) -> (t, all modules, ground[, memory]) -> the later steps' top cell: RM 1.2's
ground class starts gray and needs a few steps of history, so a robot placed in the shelter, on a
spot or in the nest reads gray first and jumps to its floor's class within about 5 steps, a jump
the later steps make rarely (and which depends on where robots start, not on the module).

Thin cells back off to coarser ones by additive smoothing with pseudo-count `prior` (alpha): a cell
with c observations gets weight c / (c + alpha) on its own counts and the rest on its parent, along
the chain (m, x) -> (m, ground, min(n, k_clip)[, memory]) -> (m, ground[, memory]) -> (all modules,
ground[, memory]) -> the next-state marginal of all modules. (The top keeps the ground class: floors
are persistent whatever the module, and a module's unconditional marginal would make a thin cell,
e.g. exploration inside the shelter, leave its floor far too often.) A module without data (a
target's new behaviour, or a behaviour state never visited) uses the pooled data of the modules
with the same behaviour code (other parameters) if there are any; else, in a state that ran
another module, that module's data (the model is then as blind as importance sampling there,
instead of guessing); else (a new state) all modules pooled. `ModuleTable.kind` records which.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import sparse

from sim.fsm import FSM, State

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
ModuleKey = tuple[int, int]

OWN, SAME_CODE, REPLACED, POOLED = 0, 1, 2, 3  # where a module's model comes from (ModuleTable.kind)
TableKey = tuple[ModuleKey, int]  # a module and the behaviour module it replaces (-1: none / not needed)
LAMBDA_BYTES = 64e6  # memory for the stored value functions of one chunk of targets (forward_gradients)


def module_key(state: State) -> ModuleKey:
    """The behaviour module a state runs, as the simulator sees it (`sim.fsm.State.module`)."""
    return state.module


@dataclass(frozen=True)
class EnvCoding:
    """Every step's environment state as one integer, and what each integer means.

    `x` (runs, robots, steps) indexes the X (ground, neighbours, memory, age class) tuples (the triples seen
    in the traces, each with every age class); `x_next` (runs, robots, steps - 1) is what step t's
    transition is learned towards (see `env_coding`); `cell_b` / `cell_c` map x to its back-off cells
    (which drop the age class), `parent_b` maps a B cell to its C cell, `single_b` marks the seen x
    that are the only seen x of their B cell (no separate level there), `triple[x]` is x's (ground,
    neighbours, memory) triple and `single_triple` marks the seen x that are the only seen x of their triple
    (always, without an age class), and `reset[x]` is the x a robot has on entering a state (x itself, or
    its entry-age-0 twin).
    """

    x: npt.NDArray[np.int32]
    x_next: npt.NDArray[np.int32]
    ground: IntArray
    neighbours: IntArray
    memory: IntArray
    age: IntArray
    cell_b: IntArray
    cell_c: IntArray
    parent_b: IntArray
    single_b: npt.NDArray[np.bool_]
    triple: IntArray
    single_triple: npt.NDArray[np.bool_]
    reset: IntArray

    @property
    def X(self) -> int:
        return int(self.ground.size)


def memory_bit(ground: npt.NDArray[np.integer]) -> npt.NDArray[np.int64]:
    """1 where the last non-gray ground class seen so far (this step included) was black, else 0."""
    T = ground.shape[-1]
    seen = np.where(ground != 1, np.arange(T, dtype=np.int32), -1)
    last = np.maximum.accumulate(seen, axis=-1)
    g_last = np.take_along_axis(ground, np.maximum(last, 0).astype(np.intp), axis=-1)
    return ((last >= 0) & (g_last == 0)).astype(np.int64)


def age_classes(age: npt.NDArray[np.integer], edges: Sequence[int]) -> npt.NDArray[np.int64]:
    """Class i of an age: edges[i-1] <= age < edges[i] (class 0 below edges[0], the last from edges[-1] on)."""
    return np.searchsorted(np.asarray(edges, dtype=np.int64), age, side="right").astype(np.int64)


def landmark_age(ground: npt.NDArray[np.integer], edges: Sequence[int]) -> npt.NDArray[np.int64]:
    """The age class of every step: the steps since the last non-gray ground class (0 on one), counted in
    classes split at `edges` (class i: edges[i-1] <= age < edges[i]); a robot that has seen none is in the
    oldest class."""
    T = ground.shape[-1]
    t = np.arange(T, dtype=np.int64)
    last = np.maximum.accumulate(np.where(ground != 1, t, -1), axis=-1)
    return age_classes(np.where(last >= 0, t - last, np.iinfo(np.int64).max), edges)


def steps_since_entry(checked: npt.NDArray[np.bool_]) -> npt.NDArray[np.int64]:
    """The steps since the robot entered its current state (0 on an entry step: `checked` False, t = 0
    included)."""
    T = checked.shape[-1]
    t = np.arange(T, dtype=np.int64)
    return t - np.maximum.accumulate(np.where(checked, -1, t), axis=-1)


def env_coding(ground: npt.NDArray[np.integer], neighbours: npt.NDArray[np.integer], k_clip: int,
               memory: bool, age: Sequence[int] = (), checked: npt.NDArray[np.bool_] | None = None,
               entry_age: Sequence[int] = ()) -> EnvCoding:
    """Code the traces' (ground, neighbours[, memory][, age class]) of every step; see `EnvCoding`.

    The age class is the landmark age (`age` edges) or the entry age (`entry_age` edges: steps since the
    robot entered its state, from `checked`), at most one of them. x is the product of the (ground,
    neighbours, memory) triples seen and every age class, so that every x has an entry-age-0 twin to which
    an entry resets it. `x_next`, what the transitions are learned towards, holds the next step's triple with
    the age class the robot would reach by staying: the entry-age reset is the target FSM's doing, applied
    by the chains (`Chains.reset`), not the world's.
    """
    if age and entry_age:
        raise ValueError("a landmark age and an entry age at once")
    g = ground.astype(np.int64)
    n = neighbours.astype(np.int64)
    mem = memory_bit(g) if memory else np.zeros_like(g)
    if entry_age:
        if checked is None:
            raise ValueError("an entry age needs the traces' checked flags")
        since = steps_since_entry(np.asarray(checked, dtype=bool))
        edges, ages, ages_next, resets = entry_age, age_classes(since, entry_age), \
            age_classes(since[..., :-1] + 1, entry_age), True
    else:
        edges, resets = age, False
        ages = landmark_age(g, age) if age else np.zeros_like(g)
        ages_next = ages[..., 1:]
    A = len(edges) + 1
    n_span = int(n.max(initial=0)) + 1
    values, inverse = np.unique((g * n_span + n) * 2 + mem, return_inverse=True)
    inverse = inverse.reshape(g.shape).astype(np.int64)
    values = np.repeat(values, A)
    xa = np.tile(np.arange(A, dtype=np.int64), values.size // A)
    xg, xn, xm = values // 2 // n_span, values // 2 % n_span, values % 2
    b_raw = (xg * (k_clip + 1) + np.minimum(xn, k_clip)) * 2 + xm
    b_values, cell_b = np.unique(b_raw, return_inverse=True)
    c_raw = xg * 2 + xm
    c_values, cell_c = np.unique(c_raw, return_inverse=True)
    parent_b = np.searchsorted(c_values, b_values // 2 // (k_clip + 1) * 2 + b_values % 2)
    X = values.size
    x = inverse * A + ages
    seen = np.bincount(x.ravel(), minlength=X) > 0
    # a B cell with one seen x has no separate level (its data would count twice); unseen x have no data
    single_b = seen & (np.bincount(cell_b[seen], minlength=b_values.size)[cell_b] == 1)
    triple = np.arange(X, dtype=np.int64) // A
    single_triple = seen & (np.bincount(triple[seen], minlength=X // A)[triple] == 1)
    reset = triple * A if resets else np.arange(X)
    return EnvCoding(x.astype(np.int32), (inverse[..., 1:] * A + ages_next).astype(np.int32),
                     xg, xn, xm, xa, cell_b.astype(np.int64), cell_c.astype(np.int64), parent_b.astype(np.int64),
                     single_b, triple, single_triple, reset.astype(np.int64))


@dataclass(frozen=True)
class EnvData:
    """Per-run sufficient statistics of the behaviour's traces for the environment model.

    `counts[e, ((tau * M + m) * X + x) * X + x']` (sparse, runs x cells: most (x, x') pairs never occur, and
    the entry age multiplies X): transitions x_t -> x_{t+1} of run e while a state running behaviour
    module `keys[m]` was current at t, for the time class tau = min(t, warmup) (tau < warmup: the
    warm-up step t itself; tau = warmup: every later step); `reward[e, tau, m, x]`: the per-robot
    rewards r_{t+1} of those steps and `rate_counts[e, tau, m, x]` their number (only the steps
    t >= `rate_from` count for the rates); `init[e, x]`: robots starting in x; `r0[e]`: sum over
    robots of r_0.
    """

    coding: EnvCoding
    keys: list[ModuleKey]
    counts: sparse.csr_matrix
    reward: FloatArray
    rate_counts: FloatArray
    init: FloatArray
    r0: FloatArray
    robots: int

    @property
    def warmup(self) -> int:
        return int(self.rate_counts.shape[1]) - 1


def time_class(t: int, warmup: int) -> int:
    """Which of the model's time classes step t's transition uses (see `EnvData`)."""
    return min(t, warmup)


def env_data(traces: Any, behaviour: FSM, step_reward: FloatArray, k_clip: int, memory: bool,
             warmup: int = 0, rate_from: int = 0, age: Sequence[int] = (), entry_age: Sequence[int] = ()) -> EnvData:
    """Collect `EnvData` from a TraceSet of `behaviour`; `step_reward` is the per-robot reward
    (runs, 1 | robots, steps); the rates use the reward records of the transitions t >= rate_from."""
    coding = env_coding(traces.ground, traces.neighbours, k_clip, memory, age, traces.checked, entry_age)
    keys: list[ModuleKey] = []
    for s in behaviour.states:
        if module_key(s) not in keys:
            keys.append(module_key(s))
    state_module = np.array([keys.index(module_key(s)) for s in behaviour.states], dtype=np.int64)
    E, N, T = traces.state.shape
    M, X, W = len(keys), coding.X, int(warmup)
    x = coding.x.astype(np.int64)
    r = np.broadcast_to(step_reward, (E, N, T))
    counts = sparse.csr_matrix((E, (W + 1) * M * X * X))
    reward = np.zeros((E, W + 1, M, X))
    rate_counts = np.zeros((E, W + 1, M, X))
    if T > 1:
        m = state_module[traces.state[..., :-1]]
        run = np.broadcast_to(np.arange(E).reshape(E, 1, 1), m.shape)
        tau = np.minimum(np.arange(T - 1), W)
        cell = ((run * (W + 1) + tau) * M + m) * X + x[..., :-1]
        within = ((tau * M + m) * X + x[..., :-1]) * X + coding.x_next  # the cell within run e's row
        counts = sparse.csr_matrix((np.ones(within.size), (run.ravel(), within.ravel())),
                                   shape=(E, (W + 1) * M * X * X))  # duplicates are summed
        late = np.broadcast_to(np.arange(T - 1) >= rate_from, cell.shape)
        reward = np.bincount(cell[late], weights=r[..., 1:][np.broadcast_to(late, r[..., 1:].shape)],
                             minlength=E * (W + 1) * M * X).reshape(E, W + 1, M, X)
        rate_counts = np.bincount(cell[late], minlength=E * (W + 1) * M * X).astype(np.float64).reshape(
            E, W + 1, M, X)
    init = np.stack([np.bincount(x[e, :, 0], minlength=X) for e in range(E)]).astype(np.float64)
    return EnvData(coding, keys, counts, reward, rate_counts, init, r[..., 0].sum(axis=1), N)


@dataclass(frozen=True)
class ModuleTable:
    """The modules the model must answer for (the behaviour's, then the targets' new ones).

    `pool[q, m]` = 1 where entry q's model is fitted on the data of behaviour module m; `kind[q]`
    is OWN (its own data), SAME_CODE (no data of its own: the modules of the same behaviour code
    with other parameters), REPLACED (no module of its code ran: the module it replaces in that
    state, so the model is as blind as importance sampling there rather than guessing) or POOLED
    (a new state with such a module: all modules pooled).
    """

    keys: list[TableKey]
    pool: FloatArray
    kind: IntArray

    def index(self, key: ModuleKey, replaces: int = -1) -> int:
        """The entry of module `key` in a state that ran behaviour module `replaces` (-1: a new state)."""
        for q in ((key, replaces), (key, -1)):
            if q in self.keys:
                return self.keys.index(q)
        raise KeyError(key)


def module_table(data: EnvData, needed: Sequence[TableKey]) -> ModuleTable:
    """Entries for the behaviour's modules plus the (module, replaced module) pairs in `needed`."""
    M, X = len(data.keys), data.coding.X
    has_data = np.asarray(data.counts.sum(axis=0)).reshape(-1, M, X, X).sum(axis=(0, 2, 3)) > 0
    keys: list[TableKey] = [(k, -1) for k in data.keys]
    for key, replaces in needed:
        if key in data.keys and has_data[data.keys.index(key)]:
            continue  # its own data
        same = any(k[0] == key[0] and has_data[m] for m, k in enumerate(data.keys))
        entry = (key, -1) if same or replaces < 0 or not has_data[replaces] else (key, replaces)
        if entry not in keys:
            keys.append(entry)
    pool = np.zeros((len(keys), M))
    kind = np.zeros(len(keys), dtype=np.int64)
    for q, (key, replaces) in enumerate(keys):
        if q < M and has_data[q]:
            pool[q, q] = 1.0
            continue
        same = np.array([k[0] == key[0] for k in data.keys]) & has_data
        if same.any():
            pool[q], kind[q] = same, SAME_CODE
        elif replaces >= 0:
            pool[q, replaces], kind[q] = 1.0, REPLACED
        else:
            pool[q], kind[q] = has_data.astype(np.float64), POOLED
    return ModuleTable(keys, pool, kind)


@dataclass(frozen=True)
class EnvModel:
    """A fitted model, batched over B sets of run weights: env[b, tau, q, x, x'], rate[b, tau, q, x]
    (tau: time class, see `EnvData`), p0[b, x] (initial environment states) and r0[b] (mean
    per-robot reward at step 0)."""

    env: FloatArray
    rate: FloatArray
    p0: FloatArray
    r0: FloatArray


def _einsum(*args: Any) -> FloatArray:
    # the one-hot and pooling contractions of `fit` as BLAS products, not numpy's default loops
    return np.einsum(*args, optimize=True)


def fit(data: EnvData, table: ModuleTable, weights: FloatArray, prior: float) -> EnvModel:
    """The smoothed model for each row of run weights (B, runs); see the module docstring."""
    w = np.atleast_2d(np.asarray(weights, dtype=np.float64))
    B, E = w.shape
    cd = data.coding
    X, M, W = cd.X, len(data.keys), data.warmup
    C_all = np.asarray(data.counts.T @ w.T).T.reshape(B, W + 1, M, X, X)
    R_all = (w @ data.reward.reshape(E, -1)).reshape(B, W + 1, M, X)
    Q_all = (w @ data.rate_counts.reshape(E, -1)).reshape(B, W + 1, M, X)  # records behind the rates
    C_beh, R_beh, Q_beh = C_all[:, W], R_all[:, W], Q_all[:, W]  # after the warm-up: the hierarchy's data
    C = _einsum("qm,bmxy->bqxy", table.pool, C_beh)
    Rs = _einsum("qm,bmx->bqx", table.pool, R_beh)
    Rn = _einsum("qm,bmx->bqx", table.pool, Q_beh)
    root_counts = C_all.sum(axis=(1, 2, 3))  # (B, X'): next-state marginal of all modules and steps
    root = (root_counts + 1e-12) / (root_counts.sum(axis=1, keepdims=True) + 1e-12 * X)
    total = Q_all.sum(axis=(1, 2, 3))
    root_rate = np.divide(R_all.sum(axis=(1, 2, 3)), total, out=np.zeros(B), where=total > 0)
    a = float(prior)
    n_b, n_c = int(cd.parent_b.size), int(cd.cell_c.max(initial=-1)) + 1
    Ab = np.zeros((X, n_b))
    Ab[np.arange(X), cd.cell_b] = 1.0
    Ac = np.zeros((X, n_c))
    Ac[np.arange(X), cd.cell_c] = 1.0
    N_A = C.sum(axis=-1)
    C_B, R_B = _einsum("bqxy,xc->bqcy", C, Ab), Rs @ Ab
    C_C, R_C = _einsum("bqxy,xc->bqcy", C, Ac), Rs @ Ac
    N_B, N_C = N_A @ Ab, N_A @ Ac
    # the top: the same ground (and memory) cell, all modules pooled (all steps), then everything pooled
    pool_C = _einsum("btmxy,xc->bcy", C_all, Ac)
    pool_R = _einsum("btmx,xc->bc", R_all, Ac)
    pool_N = pool_C.sum(axis=-1)
    pool_Rn = _einsum("btmx,xc->bc", Q_all, Ac)
    P_top = (pool_C + a * root[:, None, :]) / (pool_N + a)[..., None]  # (B, n_c, X')
    r_top = (pool_R + a * root_rate[:, None]) / (pool_Rn + a)
    Rn_A, Rn_B, Rn_C = Rn, Rn @ Ab, Rn @ Ac
    P_C = (C_C + a * P_top[:, None]) / (N_C + a)[..., None]
    P_B = (C_B + a * P_C[:, :, cd.parent_b, :]) / (N_B + a)[..., None]
    prior_A = P_B[:, :, cd.cell_b, :]
    P_A = np.where(cd.single_b[None, None, :, None], prior_A, (C + a * prior_A) / (N_A + a)[..., None])
    r_C = (R_C + a * r_top[:, None]) / (Rn_C + a)
    r_B = (R_B + a * r_C[:, :, cd.parent_b]) / (Rn_B + a)
    prior_r = r_B[:, :, cd.cell_b]
    r_A = np.where(cd.single_b[None, None, :], prior_r, (Rs + a * prior_r) / (Rn_A + a))
    env = np.empty((B, W + 1, len(table.keys), X, X))
    rate = np.empty((B, W + 1, len(table.keys), X))
    env[:, W], rate[:, W] = P_A, r_A
    if W:  # warm-up step t: (t, m, x) -> (t, all modules, x) -> (t, all modules, ground) -> later steps' top
        C_w = np.empty((B, W, len(table.keys), X, X))  # pooled per entry (0/1 pools of integer counts)
        for q, row in enumerate(table.pool):
            ms = np.flatnonzero(row)
            if ms.size == 1:
                C_w[:, :, q] = C_all[:, :W, ms[0]]
            else:
                np.sum(C_all[:, :W, ms], axis=2, out=C_w[:, :, q])
        R_w = _einsum("qm,btmx->btqx", table.pool, R_all[:, :W])
        Rn_w = _einsum("qm,btmx->btqx", table.pool, Q_all[:, :W])
        N_all_w = C_all[:, :W].sum(axis=-1)  # counts are integers: any summation order is exact
        C_t, R_t = C_all[:, :W].sum(axis=2), R_all[:, :W].sum(axis=2)  # (B, W, X, X'), (B, W, X)
        N_t, Rn_t = N_all_w.sum(axis=2), Q_all[:, :W].sum(axis=2)
        C_tc, R_tc, N_tc, Rn_tc = _einsum("btxy,xc->btcy", C_t, Ac), R_t @ Ac, N_t @ Ac, Rn_t @ Ac
        P_tc = (C_tc + a * P_top[:, None]) / (N_tc + a)[..., None]
        r_tc = (R_tc + a * r_top[:, None]) / (Rn_tc + a)
        P_t = (C_t + a * P_tc[:, :, cd.cell_c, :]) / (N_t + a)[..., None]
        r_t = (R_t + a * r_tc[:, :, cd.cell_c]) / (Rn_t + a)
        N_w = _einsum("qm,btmx->btqx", table.pool, N_all_w)
        prior_w, prior_rw = P_t[:, :, None], r_t[:, :, None]
        if not cd.single_triple.all():  # an age class: (t, q, x) -> (t, q, x's triple) first, so that a thin
            # aged cell falls back to its module's own warm-up answer, not to that of all modules pooled
            At = np.zeros((X, int(cd.triple.max(initial=0)) + 1))
            At[np.arange(X), cd.triple] = 1.0
            n_tri = At.shape[1]  # x = triple * A + age class: a triple's x are contiguous
            C_wt = C_w.reshape(B, W, -1, n_tri, X // n_tri, X).sum(axis=4)[:, :, :, cd.triple]
            R_wt, N_wt, Rn_wt = ((v @ At)[..., cd.triple] for v in (R_w, N_w, Rn_w))
            C_wt += a * prior_w
            C_wt /= (N_wt + a)[..., None]
            np.copyto(C_wt, prior_w, where=cd.single_triple[:, None])
            prior_w = C_wt
            prior_rw = np.where(cd.single_triple, prior_rw, (R_wt + a * prior_rw) / (Rn_wt + a))
        C_w += a * prior_w
        C_w /= (N_w + a)[..., None]
        env[:, :W] = C_w
        rate[:, :W] = (R_w + a * prior_rw) / (Rn_w + a)
    init = w @ data.init
    p0 = init / init.sum(axis=1, keepdims=True)
    r0 = (w @ data.r0) / (w.sum(axis=1) * data.robots)
    return EnvModel(env, rate, p0, r0)


# ---------------------------------------------------------------------------------------------
# Target chains: the target FSMs' exact transition tables on the environment states


@dataclass(frozen=True)
class Chains:
    """K target FSMs padded to S states: F[k, j, j', x] = P(j -> j' | checked step, x) (exact AutoMoDe
    marginal at x's ground and neighbour count; padding states stay put), module[k, j] into the
    ModuleTable, and reset[x]: the environment state of a robot entering a state at x
    (`EnvCoding.reset`; None: x itself)."""

    F: FloatArray
    module: IntArray
    reset: IntArray | None = None

    def part(self, rows: slice) -> Chains:
        return Chains(self.F[rows], self.module[rows], self.reset)

    @property
    def K(self) -> int:
        return int(self.F.shape[0])

    @property
    def S(self) -> int:
        return int(self.F.shape[1])


def chains(tables: Sequence[FloatArray], modules: Sequence[Sequence[int]], coding: EnvCoding) -> Chains:
    """Chains from each target's `transition_likelihood` table (S_k, n_max+1, 3, S_k) and modules."""
    K, X = len(tables), coding.X
    S = max((t.shape[0] for t in tables), default=1)
    F = np.zeros((K, S, S, X))
    mod = np.zeros((K, S), dtype=np.int64)
    for k, (tab, ms) in enumerate(zip(tables, modules, strict=True)):
        s = tab.shape[0]
        n = np.minimum(coding.neighbours, tab.shape[1] - 1)
        F[k, :s, :s] = np.moveaxis(tab[:, n, coding.ground, :], 1, 2)
        F[k, s:, s:] = np.eye(S - s)[:, :, None]
        mod[k, :s] = ms
    identity = bool(np.array_equal(coding.reset, np.arange(X)))
    return Chains(F, mod, None if identity else coding.reset)


def _groups(module: IntArray) -> list[tuple[int, tuple[IntArray, IntArray]]]:
    return [(int(m), np.nonzero(module == m)) for m in np.unique(module)]


def _successor_values(lam: FloatArray, same: npt.NDArray[np.bool_], reset: IntArray | None = None) -> FloatArray:
    """L[k, j, j', x] = lam[k, j', e', x] with e' = 0 if j' == j (stayed: checks next step) else 1 (entry,
    at x's entry twin reset[x])."""
    entering = lam[:, None, :, 1, :] if reset is None else lam[:, None, :, 1, :][..., reset]
    return np.where(same[None, :, :, None], lam[:, None, :, 0, :], entering)


def _twin_groups(reset: IntArray) -> IntArray:
    """Where each entry twin's group of x starts. The groups are contiguous (EnvCoding: x = triple * A +
    age class, reset[x] = triple * A), so `_to_entry_twins` sums each with one reduceat slice."""
    return np.flatnonzero(np.diff(reset, prepend=-1))


def _to_entry_twins(mass: FloatArray, reset: IntArray, starts: IntArray) -> FloatArray:
    """mass[..., x] moved to x's entry twin reset[x] and summed there (the adjoint of indexing by reset):
    O(X), where a 0/1 matrix product is O(X^2). `starts`: `_twin_groups(reset)`."""
    out = np.zeros_like(mass)
    out[..., reset[starts]] = np.add.reduceat(mass, starts, axis=-1)
    return out


StepHook = Callable[[int, FloatArray, FloatArray, FloatArray], None]


def backward(env: FloatArray, rate: FloatArray, ch: Chains, T: int, hook: StepHook | None = None,
             keep: bool = False, final_only: bool = False) -> tuple[FloatArray, FloatArray | None]:
    """Value functions of the targets under the model, by backward recursion over t.

    lam_t[k, j, e, x] = expected per-robot reward r_{t+1} + ... + r_{T-1} of a robot in target state
    j at step t (e = 1: its entry step) with environment state x; lam_{T-1} = 0. `env` (tau, Q, X, X)
    and `rate` (tau, Q, X) are one fitted model (step t uses time class min(t, warm-up)).
    `hook(t, lam_next, W, Rt)` sees, at each t = T-2..0, lam_{t+1}, the reward rates Rt[k, j, x] of
    step t and W[k, j, j', x] = sum_x' P(x' | module(j), x) lam_{t+1}[k, j', e(j, j'), x'] (the
    model's Q-value of choosing j' is Rt + W). Returns lam_0 and, if `keep`, every lam_t stacked
    (T, K, S, 2, X). `final_only`: the rate counts at the last transition t = T-2 only (the score is
    a final level, see `estimators.model_based`).
    """
    K, S, X, warm = ch.K, ch.S, env.shape[-1], env.shape[0] - 1
    rates = rate[:, ch.module]  # (tau, K, S, X)
    same = np.eye(S, dtype=bool)
    groups = _groups(ch.module)
    lam = np.zeros((K, S, 2, X))
    stored = np.zeros((T, K, S, 2, X)) if keep else None
    W = np.empty((K, S, S, X))
    diag = np.arange(S)
    for t in range(T - 2, -1, -1):
        tau = time_class(t, warm)
        Rt = rates[tau] if not final_only or t == T - 2 else np.zeros_like(rates[tau])
        L = _successor_values(lam, same, ch.reset)
        for m, (kk, jj) in groups:
            W[kk, jj] = (L[kk, jj].reshape(-1, X) @ env[tau, m].T).reshape(-1, S, X)
        if hook is not None:
            hook(t, lam, W, Rt)
        new = np.empty_like(lam)
        new[:, :, 1, :] = Rt + W[:, diag, diag, :]
        new[:, :, 0, :] = Rt + np.einsum("kjax,kjax->kjx", ch.F, W)
        lam = new
        if stored is not None:
            stored[t] = lam
    return lam, stored


SourceHook = Callable[[int, slice], tuple[FloatArray | None, FloatArray | None]]


class _StepPairs:
    """out[tau] += y_t^T L_t over steps t (y_t, L_t: (k, S, S, X); the product pairs x with x' over S),
    a block of steps at a time: one step's (X x S) by (S x X) product is too thin for BLAS, a block's
    (X x block*S) by (block*S x X) is not (5x faster at X = 160)."""

    def __init__(self, out: FloatArray, block: int = 32) -> None:
        self.out, self.n, self.tau = out, 0, 0
        k, S, X = out.shape[1], out.shape[2], out.shape[-1]
        self.y = np.empty((k, S, block, S, X))
        self.L = np.empty_like(self.y)

    def add(self, tau: int, y: FloatArray, L: FloatArray) -> None:
        if self.n and (tau != self.tau or self.n == self.y.shape[2]):
            self.flush()
        self.tau = tau
        self.y[:, :, self.n], self.L[:, :, self.n] = y, L
        self.n += 1

    def flush(self) -> None:
        if self.n:
            k, S, _, _, X = self.y.shape
            y = self.y[:, :, : self.n].reshape(k, S, -1, X)
            self.out[self.tau] += np.swapaxes(y, 2, 3) @ self.L[:, :, : self.n].reshape(k, S, -1, X)
            self.n = 0


def adjoint(env: FloatArray, rate: FloatArray, ch: Chains, T: int, start: FloatArray,
            source: SourceHook | None = None, final_only: bool = False) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Derivatives, with respect to the fitted model, of linear functionals of the value functions.

    The functional is J = sum_t <xi-sources, lam_t> minus Q-terms: `start` (K, S, 2, X) weighs
    lam_0; `source(t, targets)` may return q_t (k, S, S, X), weights of the model's Q-values
    rate + W_t[k, j, j', x] to subtract, and m_{t+1} (k, S, 2, X), weights of lam_{t+1} to add.
    With start = p0 in (state 0, entry) and no sources, J is the model's per-robot value; with the
    doubly robust estimator's weighted empirical measures, J is its model-dependent part.

    Returns G (K, tau, Q, X, X) = dJ / d env, Gr (K, tau, Q, X) = dJ / d rate and lam_0 (K, S, 2, X)
    (dJ / d start). A forward pass pushes the signed measure xi_{t+1} = push(mix(xi_t) - q_t) +
    m_{t+1} through the chain and pairs it with the stored lam_{t+1} (one chunk of targets at a time).
    """
    K, S, X, Q, n_tau = ch.K, ch.S, env.shape[-1], env.shape[1], env.shape[0]
    G = np.zeros((K, n_tau, Q, X, X))
    Gr = np.zeros((K, n_tau, Q, X))
    lam_first = np.zeros((K, S, 2, X))
    chunk = max(1, int(LAMBDA_BYTES // (8 * max(T, 1) * S * 2 * X)))
    same = np.eye(S, dtype=bool)
    diag = np.arange(S)
    twin_starts = None if ch.reset is None else _twin_groups(ch.reset)  # once: the loop below is per step
    for lo in range(0, K, chunk):
        part = slice(lo, min(K, lo + chunk))
        sub = ch.part(part)
        kc = sub.K
        lam0, lams = backward(env, rate, sub, T, keep=True, final_only=final_only)
        lam_first[part] = lam0
        groups = _groups(sub.module)
        d = start[part].copy()
        Gj = np.zeros((n_tau, kc, S, X, X))
        Grj = np.zeros((n_tau, kc, S, X))
        z = np.empty((kc, S, S, X))
        pairs = _StepPairs(Gj)
        for t in range(T - 1):
            tau = time_class(t, n_tau - 1)
            y = d[:, :, 0, None, :] * sub.F
            y[:, diag, diag, :] += d[:, :, 1, :]  # entry steps stay (nothing is checked)
            q, m_next = source(t, part) if source is not None else (None, None)
            if q is not None:
                y -= q
            pairs.add(tau, y, _successor_values(lams[t + 1], same, sub.reset))
            if not final_only or t == T - 2:
                Grj[tau] += y.sum(axis=2)
            for m, (kk, jj) in groups:
                z[kk, jj] = (y[kk, jj].reshape(-1, X) @ env[tau, m]).reshape(-1, S, X)
            nxt = np.empty_like(d)
            stay = z[:, diag, diag, :]
            nxt[:, :, 0, :] = stay
            nxt[:, :, 1, :] = z.sum(axis=1) - stay
            if sub.reset is not None:  # the robots entering a state move to their x's entry twin
                nxt[:, :, 1, :] = _to_entry_twins(nxt[:, :, 1, :], sub.reset, twin_starts)
            d = nxt if m_next is None else nxt + m_next
        pairs.flush()
        rows = np.arange(lo, lo + kc)
        for tau in range(n_tau):
            for j in range(S):
                np.add.at(G, (rows, tau, sub.module[:, j]), Gj[tau, :, j])
                np.add.at(Gr, (rows, tau, sub.module[:, j]), Grj[tau, :, j])
    return G, Gr, lam_first


def start_measure(p0: FloatArray, ch: Chains) -> FloatArray:
    """The model's initial distribution for every target: state 0, entry step, environment p0."""
    start = np.zeros((ch.K, ch.S, 2, p0.shape[-1]))
    start[:, 0, 1, :] = p0
    return start
