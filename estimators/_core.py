"""The shared machinery of the estimators: targets, likelihood tables, per-step log ratios, bootstrap.

A `Neighbourhood` holds one behaviour FSM, its traces and the targets to score. Everything that
depends only on the behaviour (the cell index of every step, log P_b, rewards, visits) is computed
once and cached; each target then costs one table of log ratios and one gather over the traces.

Every estimator returns, per target, *per-run statistics* and a `combine` function of run counts:
the point estimate is `combine` with every run counted once, and the bootstrap over whole runs
(the robots of a run are correlated) is the same `combine` with multinomial counts, so resampling
costs no recomputation.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import sparse
from threadpoolctl import threadpool_limits

from sim.errors import FSMError, PfsmError
from sim.fsm import FSM, Variant, emit_fsm, parse_fsm, state_index_map, transition_likelihood
from sim.trace import TraceSet

FloatArray = npt.NDArray[np.float64]
ZERO_LOG = -1e12  # stands for log 0 inside matrix products (see Neighbourhood.log_ratio_matrix)
LIKELIHOODS = ("automode", "seed")
REWARDS = ("swarm", "credit", "auto")  # auto: the credit when the traces have it, else swarm


class EstimatorError(PfsmError, ValueError):
    """A bad estimator name or option, a target that does not fit the behaviour, or unusable traces."""


@dataclass(frozen=True)
class Prediction:
    """One target's predicted mean score.

    `ess` is the effective sample size (sum w)^2 / sum w^2 of the importance weights (None for
    estimators without weights); `interval` the bootstrap interval over whole runs when asked
    (`ci=True`); `extra` holds estimator-specific diagnostics (all plain floats).
    """

    value: float
    ess: float | None = None
    interval: tuple[float, float] | None = None
    estimator: str = ""
    target: str = ""
    extra: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class RunStats:
    """What an estimator computed for one target: `combine(counts)` maps run counts (B, runs) to (B,) values.

    `combine` is exact (the estimator on the traces with runs repeated `counts` times). Estimators
    whose exact recomputation is costly (a T-step propagation per resample) may add `bootstrap`, a
    cheaper approximation of `combine` (e.g. first order around all counts = 1) that the bootstrap
    interval then uses; the point estimate always comes from `combine`.
    """

    combine: Callable[[FloatArray], FloatArray]
    ess: float | None = None
    extra: dict[str, float] = field(default_factory=dict)
    bootstrap: Callable[[FloatArray], FloatArray] | None = None


@dataclass(frozen=True)
class Target:
    """A target FSM with its state map from the behaviour's states (-1: removed) and a label."""

    fsm: FSM
    state_map: npt.NDArray[np.int64]
    label: str

    @property
    def removed(self) -> npt.NDArray[np.bool_]:
        return self.state_map < 0


def as_target(behaviour: FSM, target: FSM | Variant, index: int) -> Target:
    """Check a target against the behaviour and give it an explicit state map."""
    if isinstance(target, Variant):
        fsm, mapping, label = target.fsm, target.state_map, target.label
        if len(mapping) != behaviour.n_states:
            raise EstimatorError(f"target {index}: state map has {len(mapping)} entries, the behaviour "
                                 f"has {behaviour.n_states} states")
        kept = [m for m in mapping if m is not None]
        if any(not isinstance(m, int | np.integer) or not 0 <= m < fsm.n_states for m in kept):
            raise EstimatorError(f"target {index}: state map {mapping} names states outside 0.."
                                 f"{fsm.n_states - 1}")
        if len(set(kept)) != len(kept):
            raise EstimatorError(f"target {index}: state map {mapping} maps two states onto one")
    elif isinstance(target, FSM):
        fsm, label = target, ""
        if fsm.n_states != behaviour.n_states:
            raise EstimatorError(f"target {index} has {fsm.n_states} states, the behaviour "
                                 f"{behaviour.n_states}: pass a sim.fsm.Variant with its state map")
        mapping = tuple(range(fsm.n_states))
    else:
        raise EstimatorError(f"target {index}: expected an FSM or a Variant, got {type(target).__name__}")
    if not label:
        label = fsm.id if fsm.id is not None else emit_fsm(fsm, with_id=False)
    state_map = state_index_map(mapping)
    return Target(fsm, state_map, label)


class Neighbourhood:
    """One behaviour, its traces and the targets to score; caches every per-behaviour quantity.

    `behaviour=None` takes the FSM recorded in the traces. Raises `EstimatorError` if the traces
    do not fit the behaviour (another FSM, a step impossible under the behaviour).
    """

    def __init__(self, behaviour: FSM | None, targets: Sequence[FSM | Variant], traces: TraceSet) -> None:
        if not isinstance(traces, TraceSet):
            raise EstimatorError(f"traces must be a sim.trace.TraceSet, got {type(traces).__name__}")
        recorded = None
        if traces.fsm:
            try:
                recorded = parse_fsm(traces.fsm, max_states=None)
            except FSMError as exc:
                raise EstimatorError(f"the traces' FSM text is invalid: {exc}") from None
        if behaviour is None:
            if recorded is None:
                raise EstimatorError("no behaviour FSM given and the traces do not record one")
            behaviour = recorded
        elif recorded is not None and emit_fsm(recorded, with_id=False) != emit_fsm(behaviour, with_id=False):
            raise EstimatorError("the traces are of another FSM than the behaviour given: "
                                 f"{emit_fsm(recorded, with_id=False)!r}")
        self.behaviour = behaviour
        self.traces = traces
        self.targets = [as_target(behaviour, t, k) for k, t in enumerate(targets)]
        self.S = behaviour.n_states
        self.E, self.N, self.T = traces.state.shape
        if self.E == 0 or self.N == 0 or self.T == 0:
            raise EstimatorError(f"empty traces ({self.E} runs x {self.N} robots x {self.T} steps)")
        self._check_traces()
        self.n_max = int(traces.neighbours.max())
        self._cache: dict[Any, Any] = {}

    # -- validation ---------------------------------------------------------------------------

    def _check_traces(self) -> None:
        tr, S = self.traces, self.S
        for name in ("state", "next_state"):
            a = getattr(tr, name)
            if a.min() < 0 or a.max() >= S:
                raise EstimatorError(f"traces: {name} outside 0..{S - 1} for a {S}-state behaviour")
        if tr.ground.max() > 2:
            raise EstimatorError("traces: ground class above 2 (expected 0 black, 1 gray, 2 white)")
        if np.any(tr.state[..., 0] != 0):
            raise EstimatorError("traces: a robot does not start in the initial state 0")
        if np.any(tr.checked[..., 0]):
            raise EstimatorError("traces: step 0 is marked as checked (it is an entry step)")
        jumps = ~tr.checked & (tr.state != tr.next_state)
        if jumps.any():
            e, i, t = np.argwhere(jumps)[0]
            raise EstimatorError(f"traces: run {e} robot {i} step {t} changes state on an entry step")
        chain = tr.state[..., 1:] != tr.next_state[..., :-1]
        if chain.any():
            e, i, t = np.argwhere(chain)[0]
            raise EstimatorError(f"traces: run {e} robot {i}: state[{t + 1}] != next_state[{t}]")

    # -- per-behaviour quantities -------------------------------------------------------------

    @property
    def n_cells(self) -> int:
        return self.S * (self.n_max + 1) * 3 * self.S

    @cached_property
    def cell(self) -> npt.NDArray[np.int32]:
        """Flat index of (state, n, ground, next_state) for every step; entry steps -> n_cells (a 0 slot)."""
        tr = self.traces
        idx = tr.state.astype(np.int32) * (self.n_max + 1) + tr.neighbours
        idx = (idx * 3 + tr.ground) * self.S + tr.next_state
        return np.where(tr.checked, idx, np.int32(self.n_cells)).astype(np.int32)

    def _table(self, fsm: FSM, model: str) -> FloatArray:
        key = ("table", emit_fsm(fsm, with_id=False), model)
        if key not in self._cache:
            self._cache[key] = transition_likelihood(fsm, self.n_max, model=model)
        return self._cache[key]

    def log_pb(self, model: str) -> FloatArray:
        """Flat log P_b table; checks that every checked step of the traces is possible under b."""
        key = ("log_pb", model)
        if key not in self._cache:
            pb = self._table(self.behaviour, model).ravel()
            observed = pb[np.minimum(self.cell, self.n_cells - 1)]
            impossible = self.traces.checked & (observed <= 0)
            if impossible.any():
                e, i, t = np.argwhere(impossible)[0]
                tr = self.traces
                raise EstimatorError(
                    f"traces: run {e} robot {i} step {t} (state {tr.state[e, i, t]} -> "
                    f"{tr.next_state[e, i, t]}, n={tr.neighbours[e, i, t]}, ground={tr.ground[e, i, t]}) has "
                    f"probability 0 under the behaviour ({model} likelihood): not traces of this FSM?")
            with np.errstate(divide="ignore"):
                self._cache[key] = np.log(pb)
        return self._cache[key]

    def log_ratio_table(self, k: int, model: str) -> FloatArray:
        """Flat table of log(P_pi / P_b) over cells, plus a trailing 0 for entry steps; -inf where P_pi = 0."""
        target = self.targets[k]
        m = target.state_map
        keep = m >= 0
        mm = np.where(keep, m, 0)
        pt = self._table(target.fsm, model)[mm][:, :, :, mm]
        pt = pt * keep[:, None, None, None] * keep[None, None, None, :]
        lpb = self.log_pb(model)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(np.isfinite(lpb), np.log(pt.ravel()) - lpb, 0.0)
        return np.append(ratio, 0.0)

    def init_ok(self, k: int) -> npt.NDArray[np.bool_]:
        """Per target: whether the target's initial state is the image of the trace's initial state."""
        return self.targets[k].state_map[0] == 0

    def log_ratio(self, k: int, model: str) -> FloatArray:
        """log rho_t for every (run, robot, step) of target k; the initial-state factor sits at t = 0."""
        logr = np.take(self.log_ratio_table(k, model), self.cell)
        if not self.init_ok(k):
            logr[..., 0] = -np.inf  # the target never starts where the traces start
        return logr

    def resolve_reward(self, reward: str) -> str:
        """"auto" -> "credit" when the traces carry per-robot credit, else "swarm"; others unchanged."""
        if reward == "auto":
            return "credit" if self.traces.credit is not None else "swarm"
        return reward

    def step_reward(self, reward: str) -> FloatArray:
        """Per-robot reward per step: r_t / N broadcast as (runs, 1, steps), or the credit (runs, robots, steps)."""
        tr = self.traces
        reward = self.resolve_reward(reward)
        if reward == "swarm":
            if tr.reward is None:
                raise EstimatorError("this estimator needs per-step rewards, and the traces have none "
                                     "(an AutoMoDe history without objective lines?)")
            return (tr.reward / self.N)[:, None, :]
        if tr.credit is None:
            raise EstimatorError("reward='credit' needs per-robot reward credit, and the traces have none "
                                 "(the mission does not provide it)")
        return tr.credit

    def episode_return(self, reward: str) -> FloatArray:
        """Per-robot return (runs, robots): F_e / N (swarm, from the scores) or the sum of its credit."""
        reward = self.resolve_reward(reward)
        if reward == "swarm":
            return np.broadcast_to((self.traces.scores / self.N)[:, None], (self.E, self.N))
        return self.step_reward("credit").sum(axis=-1)

    @cached_property
    def state_steps(self) -> FloatArray:
        """k_s: steps each robot spent in each state, (runs, robots, states)."""
        st = self.traces.state
        return np.stack([(st == s).sum(axis=-1) for s in range(self.S)], axis=-1).astype(np.float64)

    @cached_property
    def observed(self) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int32]]:
        """The distinct cells of the checked steps, and each step's index among them (-1 on entry steps)."""
        present = np.bincount(self.cell.ravel(), minlength=self.n_cells + 1)[: self.n_cells] > 0
        cells = np.flatnonzero(present)
        lookup = np.full(self.n_cells + 1, -1, dtype=np.int32)  # the entry-step slot stays -1
        lookup[cells] = np.arange(cells.size, dtype=np.int32)
        return cells, lookup[self.cell]

    def log_ratio_matrix(self, model: str) -> FloatArray:
        """log rho of every target on the observed cells, (cells, targets), with ZERO_LOG for rho = 0.

        A finite stand-in for -inf lets sums of log ratios run through matrix products: any sum
        holding a zero stays below ZERO_LOG / 10 (finite log ratios are at most ~1500 per step).
        """
        def make() -> FloatArray:
            cells, _ = self.observed
            table = np.stack([self.log_ratio_table(k, model)[cells] for k in range(len(self.targets))], axis=1)
            return np.where(np.isneginf(table), ZERO_LOG, table).reshape(cells.size, len(self.targets))
        return self.cached(("log_ratio_matrix", model), make)

    def segment_log_sums(self, rows: npt.NDArray[np.int64], n_rows: int, model: str, key: Any,
                         columns: slice = slice(None)) -> FloatArray:
        """Sums of log rho over groups of checked steps, for the targets in `columns`: (n_rows, targets).

        `rows` (runs, robots, steps) assigns each step to a row (-1: not counted); the count matrix
        rows x cells is built once per `key` and multiplied by the log-ratio matrix of all targets.
        Sums holding a zero come back as -inf.
        """
        def make() -> Any:
            _, index = self.observed
            use = (rows >= 0) & (index >= 0)
            r, c = rows[use], index[use]
            order = np.argsort(r, kind="stable") if np.any(r[1:] < r[:-1]) else slice(None)
            r, c = r[order], c[order]
            indptr = np.zeros(n_rows + 1, dtype=np.int64)
            np.cumsum(np.bincount(r, minlength=n_rows), out=indptr[1:])
            # repeated (row, cell) entries are kept: CSR products sum them, and no sort is needed
            return sparse.csr_matrix((np.ones(c.size), c, indptr), shape=(n_rows, self.observed[0].size))
        counts = self.cached(("segment_counts", key), make)
        sums = np.asarray(counts @ self.log_ratio_matrix(model)[:, columns])
        return np.where(sums < ZERO_LOG / 10, -np.inf, sums)

    def episode_log_weights(self, model: str) -> FloatArray:
        """log of every target's whole-episode weight prod_t rho_t, (targets, runs, robots); cached."""
        def make() -> FloatArray:
            cells, index = self.observed
            n_ep = self.E * self.N
            episode = np.broadcast_to(np.arange(n_ep).reshape(self.E, self.N, 1), index.shape)
            use = index >= 0
            counts = np.bincount(episode[use] * cells.size + index[use], minlength=n_ep * cells.size)
            lw = counts.reshape(n_ep, cells.size).astype(np.float64) @ self.log_ratio_matrix(model)
            lw = np.where(lw < ZERO_LOG / 10, -np.inf, lw).T.reshape(len(self.targets), self.E, self.N)
            for k in range(len(self.targets)):
                if not self.init_ok(k):
                    lw[k] = -np.inf
            return lw
        return self.cached(("episode_log_weights", model), make)

    def episode_log_weight(self, k: int, model: str) -> FloatArray:
        """log of target k's whole-episode weight prod_t rho_t, (runs, robots)."""
        return self.episode_log_weights(model)[k]

    def estimate(self, name: str, **options: Any) -> list[Prediction]:
        """Score every target with estimator `name` (see `estimators.estimate`); reuses this object's caches."""
        return run_estimator(self, name, options)

    def cached(self, key: Any, make: Callable[[], Any]) -> Any:
        """A per-behaviour quantity computed once per neighbourhood (keyed by estimator options)."""
        if key not in self._cache:
            self._cache[key] = make()
        return self._cache[key]


# ---------------------------------------------------------------------------------------------
# Small numeric helpers shared by the estimators


def discounted_returns(r: FloatArray, gamma: float) -> FloatArray:
    """g_t = r_t + gamma g_{t+1} along the last axis (the return-to-go of every step), in one filter pass."""
    from scipy.signal import lfilter  # scipy.signal takes ~1 s to import: only when an estimator needs it

    return lfilter([1.0], [1.0, -gamma], r[..., ::-1], axis=-1)[..., ::-1]


def ess(log_w: FloatArray) -> float:
    """Effective sample size (sum w)^2 / sum w^2 of weights given by their logs (scale-free); 0 if all zero."""
    lw = np.asarray(log_w, dtype=np.float64).ravel()
    if lw.size == 0 or not np.isfinite(lw.max(initial=-np.inf)):
        return 0.0
    w = np.exp(lw - lw.max())
    return float(w.sum() ** 2 / np.dot(w, w))


def episode_weight_stats(combine: Callable[[FloatArray], FloatArray], log_w: FloatArray) -> RunStats:
    """RunStats of an estimator with one weight per robot episode: its ESS and the share of zero weights."""
    return RunStats(combine, ess(log_w), {"zero_weight_fraction": float(np.mean(np.isneginf(log_w)))})


def shift(log_w: FloatArray) -> float:
    """A common log scale for weights: the largest finite log weight, 0 if there is none."""
    top = np.max(log_w, initial=-np.inf)
    return float(top) if np.isfinite(top) else 0.0


def safe_div(num: FloatArray, den: FloatArray, fill: float = 0.0) -> FloatArray:
    """num / den with `fill` where den == 0 (the estimators' zero-weight-sum rules)."""
    num, den = np.broadcast_arrays(np.asarray(num, dtype=np.float64), np.asarray(den, dtype=np.float64))
    out = np.full(num.shape, fill, dtype=np.float64)
    np.divide(num, den, out=out, where=den != 0)
    return out


def run_mean(counts: FloatArray, per_run: FloatArray) -> FloatArray:
    """Run-count-weighted mean over runs: counts (B, E), per_run (E, ...) -> (B, ...)."""
    flat = per_run.reshape(per_run.shape[0], -1)
    out = counts @ flat / counts.sum(axis=1, keepdims=True)
    return out.reshape((counts.shape[0],) + per_run.shape[1:])


def run_sum(counts: FloatArray, per_run: FloatArray) -> FloatArray:
    """Run-count-weighted sum over runs: counts (B, E), per_run (E, ...) -> (B, ...)."""
    flat = per_run.reshape(per_run.shape[0], -1)
    return (counts @ flat).reshape((counts.shape[0],) + per_run.shape[1:])


# ---------------------------------------------------------------------------------------------
# Registry


EstimatorFn = Callable[[Neighbourhood, Mapping[str, Any]], list[RunStats]]


@dataclass(frozen=True)
class EstimatorInfo:
    """A registered estimator: name, one-line description, options with defaults, and its function."""

    name: str
    description: str
    options: Mapping[str, Any]
    func: EstimatorFn
    needs_rewards: bool = False


COMMON_OPTIONS: dict[str, Any] = {
    "likelihood": "automode",  # step likelihood model: "automode" (exact) or "seed"
    "reward": "swarm",  # per-robot reward: "swarm" (r_t / N) or "credit" (the mission's per-robot credit)
    "ci": False,  # bootstrap interval over whole runs
    "n_boot": 200,  # bootstrap resamples
    "level": 0.95,  # interval coverage
    "seed": 0,  # bootstrap seed
}

#: filled by the estimator modules as the package imports them (estimators/__init__.py): importing any
#: `estimators.X` runs the package first, so every built-in is registered before a lookup
_REGISTRY: dict[str, EstimatorInfo] = {}


def register_estimator(name: str, description: str, options: Mapping[str, Any] | None = None, *,
                       needs_rewards: bool = False) -> Callable[[EstimatorFn], EstimatorFn]:
    """Decorator: register an estimator function `(neighbourhood, options) -> [RunStats per target]`."""
    def wrap(func: EstimatorFn) -> EstimatorFn:
        _REGISTRY[name] = EstimatorInfo(name, description, dict(options or {}), func, needs_rewards)
        return func
    return wrap


def check_options(name: str, options: Mapping[str, Any]) -> dict[str, Any]:
    """Estimator `name`'s options with their defaults, every value checked: a bad one raises EstimatorError
    before any run (a search checks its ranker's options this way before it simulates)."""
    return _check_options(get_estimator(name), options)


def get_estimator(name: str) -> EstimatorInfo:
    if name not in _REGISTRY:
        raise EstimatorError(f"unknown estimator {name!r}; known: {', '.join(sorted(_REGISTRY))}")
    return _REGISTRY[name]


def list_estimators() -> list[dict[str, Any]]:
    """Every registered estimator: name, description, its own options and the common ones, with defaults."""
    return [{"name": info.name, "description": info.description, "options": dict(info.options),
             "common_options": dict(COMMON_OPTIONS), "needs_rewards": info.needs_rewards}
            for info in _REGISTRY.values()]


def _check_options(info: EstimatorInfo, options: Mapping[str, Any]) -> dict[str, Any]:
    allowed = {**COMMON_OPTIONS, **info.options}
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise EstimatorError(f"estimator {info.name!r} has no option {unknown[0]!r}; its options: "
                             f"{', '.join(sorted(allowed))}")
    opts = {**allowed, **options}
    if opts["likelihood"] not in LIKELIHOODS:
        raise EstimatorError(f"likelihood={opts['likelihood']!r}: expected one of {', '.join(LIKELIHOODS)}")
    if opts["reward"] not in REWARDS:
        raise EstimatorError(f"reward={opts['reward']!r}: expected one of {', '.join(REWARDS)}")
    if not isinstance(opts["ci"], bool | np.bool_):
        raise EstimatorError(f"ci={opts['ci']!r}: expected True or False")
    if not _is_int(opts["n_boot"]) or opts["n_boot"] < 1:
        raise EstimatorError(f"n_boot={opts['n_boot']!r}: expected an integer >= 1")
    if not _is_real(opts["level"]) or not 0 < opts["level"] < 1:
        raise EstimatorError(f"level={opts['level']!r}: expected a number strictly between 0 and 1")
    if not _is_int(opts["seed"]) or opts["seed"] < 0:
        raise EstimatorError(f"seed={opts['seed']!r}: expected an integer >= 0")
    if "gamma" in opts and (not _is_real(opts["gamma"]) or not 0 < opts["gamma"] <= 1):
        raise EstimatorError(f"gamma={opts['gamma']!r}: expected a number in (0, 1]")
    if "window" in opts and opts["window"] is not None and (not _is_int(opts["window"]) or opts["window"] < 1):
        raise EstimatorError(f"window={opts['window']!r}: expected None or an integer >= 1")
    if "strata" in opts and opts["strata"] is not None and (not _is_int(opts["strata"]) or opts["strata"] < 1):
        raise EstimatorError(f"strata={opts['strata']!r}: expected None or an integer >= 1")
    if "impossible" in opts and opts["impossible"] not in ("drop", "lower"):
        raise EstimatorError(f"impossible={opts['impossible']!r}: expected 'drop' or 'lower'")
    return opts


def _is_int(x: Any) -> bool:
    return isinstance(x, int | np.integer) and not isinstance(x, bool)


def _is_real(x: Any) -> bool:
    return isinstance(x, int | float | np.integer | np.floating) and not isinstance(x, bool) and np.isfinite(x)


def run_estimator(nb: Neighbourhood, name: str, options: Mapping[str, Any]) -> list[Prediction]:
    """Score every target of `nb` with one estimator; bootstrap intervals when `ci` is set.

    BLAS runs on one thread: the products are small (X ~ 160 environment states), where a second
    thread costs more than it gives, and it costs 8x when simulation workers hold the cores."""
    with threadpool_limits(limits=1, user_api="blas"):
        return _run_estimator(nb, name, options)


def _run_estimator(nb: Neighbourhood, name: str, options: Mapping[str, Any]) -> list[Prediction]:
    info = get_estimator(name)
    opts = _check_options(info, options)
    opts["reward"] = nb.resolve_reward(opts["reward"])
    stats = info.func(nb, opts)
    ones = np.ones((1, nb.E))
    counts = None
    if opts["ci"]:
        rng = np.random.default_rng(opts["seed"])
        counts = rng.multinomial(nb.E, np.full(nb.E, 1.0 / nb.E), size=opts["n_boot"]).astype(np.float64)
    alpha = (1.0 - opts["level"]) / 2.0
    out = []
    for target, st in zip(nb.targets, stats, strict=True):
        with np.errstate(over="ignore", invalid="ignore"):
            value = float(st.combine(ones)[0])
            interval = None
            if counts is not None:
                boot = (st.bootstrap or st.combine)(counts)
                lo, hi = np.quantile(boot, [alpha, 1.0 - alpha])
                interval = (float(lo), float(hi))
        out.append(Prediction(value=value, ess=st.ess, interval=interval, estimator=name,
                              target=target.label, extra=dict(st.extra)))
    return out


@dataclass(frozen=True)
class Improvement:
    """A target's predicted gain over the behaviour FSM itself, with its uncertainty.

    `delta` compares the target's estimate with the same estimator's estimate of the behaviour on
    the same traces (an estimator's scale need not be the mean score: D_WIS sums discounted
    per-state returns), and the bootstrap resamples whole runs with the same counts for both, so
    the uncertainty is that of the difference. `flat`: delta is 0 in every resample, i.e. the
    traces hold no evidence about the change (all weights 1, or no reward the weights could move).
    """

    value: float
    delta: float
    p_improve: float  # share of resamples with delta > 0
    expected_gain: float  # mean over resamples of max(delta, 0)
    lower: float  # the (1 - level) / 2 quantile of delta
    upper: float  # the (1 + level) / 2 quantile of delta
    ess: float | None
    flat: bool


def estimate_improvement(nb: Neighbourhood, name: str, options: Mapping[str, Any]) -> list[Improvement]:
    """`Improvement` of every target of `nb` (whose last target must be the behaviour itself)."""
    info = get_estimator(name)
    opts = _check_options(info, options)
    opts["reward"] = nb.resolve_reward(opts["reward"])
    stats = info.func(nb, opts)
    rng = np.random.default_rng(opts["seed"])
    counts = np.vstack([np.ones((1, nb.E)),
                        rng.multinomial(nb.E, np.full(nb.E, 1.0 / nb.E), size=opts["n_boot"]).astype(np.float64)])
    with np.errstate(over="ignore", invalid="ignore"):
        values = np.stack([(st.bootstrap or st.combine)(counts) for st in stats])  # (targets, 1 + B)
        values[:, 0] = [float(st.combine(counts[:1])[0]) for st in stats]
    base = values[-1]
    alpha = (1.0 - opts["level"]) / 2.0
    out = []
    for st, row in zip(stats[:-1], values[:-1], strict=True):
        delta = np.nan_to_num(row - base, nan=0.0)
        boot = delta[1:]
        scale = max(1.0, float(np.abs(base).max()))
        out.append(Improvement(value=float(row[0]), delta=float(delta[0]), p_improve=float(np.mean(boot > 0)),
                               expected_gain=float(np.mean(np.maximum(boot, 0.0))),
                               lower=float(np.quantile(boot, alpha)), upper=float(np.quantile(boot, 1.0 - alpha)),
                               ess=st.ess,
                               flat=bool(np.all(np.abs(delta) <= 1e-9 * scale))))
    return out


def decision_log_weights(logr: FloatArray, window: int | None) -> FloatArray:
    """log w_{t-L+1:t} = sum of log rho_u over the last L steps up to t (all steps from 0 if L is None).

    Zeros (log rho = -inf) are counted apart, so that window differences never meet inf - inf.
    """
    T = logr.shape[-1]
    if window is None or window >= T:
        return np.cumsum(logr, axis=-1)
    zero = np.isneginf(logr)
    csum = np.cumsum(np.where(zero, 0.0, logr), axis=-1)
    czero = np.cumsum(zero, axis=-1, dtype=np.int32)
    csum[..., window:] = csum[..., window:] - csum[..., :-window]
    czero[..., window:] = czero[..., window:] - czero[..., :-window]
    return np.where(czero > 0, -np.inf, csum)
