"""How the thesis scores estimators (estimators.md section 4): NSE, Pearson, Spearman, p_k(N);
plus the within-base mean Spearman and the coverage of predicted intervals."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from estimators._core import EstimatorError


def nse(measured: npt.ArrayLike, predicted: npt.ArrayLike) -> npt.NDArray[np.float64] | float:
    """Normalised squared error per target: (J - P)^2 / J if J > 0 else P^2 (J measured, P predicted)."""
    J = np.asarray(measured, dtype=np.float64)
    P = np.asarray(predicted, dtype=np.float64)
    J, P = np.broadcast_arrays(J, P)
    out = np.where(J > 0, (J - P) ** 2 / np.where(J > 0, J, 1.0), P**2)
    return float(out) if out.ndim == 0 else out


def _pair(measured: npt.ArrayLike, predicted: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    J = np.asarray(measured, dtype=np.float64).ravel()
    P = np.asarray(predicted, dtype=np.float64).ravel()
    if J.size != P.size:
        raise EstimatorError(f"{J.size} measured scores but {P.size} predictions")
    if J.size < 2:
        raise EstimatorError("a correlation needs at least 2 targets")
    return J, P


def pearson(measured: npt.ArrayLike, predicted: npt.ArrayLike) -> float:
    """Pearson correlation of predictions with measured scores (nan if either is constant)."""
    J, P = _pair(measured, predicted)
    if np.ptp(J) == 0 or np.ptp(P) == 0:
        return math.nan
    from scipy import stats  # imported on use: scipy.stats costs ~0.5 s at start-up

    return float(stats.pearsonr(J, P).statistic)


def spearman(measured: npt.ArrayLike, predicted: npt.ArrayLike) -> float:
    """Spearman rank correlation of predictions with measured scores (nan if either is constant)."""
    J, P = _pair(measured, predicted)
    if np.ptp(J) == 0 or np.ptp(P) == 0:
        return math.nan
    from scipy import stats

    return float(stats.spearmanr(J, P).statistic)


def _check_pk(j_orig: float, measured: np.ndarray, k: int) -> None:
    if not j_orig > 0:
        raise EstimatorError(f"p_k needs the original FSM's score J_orig > 0, got {j_orig}")
    if not 1 <= k <= measured.size:
        raise EstimatorError(f"p_k: k = {k} outside 1..{measured.size} (the neighbourhood size)")


def p_k(j_orig: float, measured: npt.ArrayLike, predicted: npt.ArrayLike, k: int) -> float:
    """(J_orig - max of J over the k targets ranked best by prediction) / J_orig; lower is better,
    negative = an improvement was found.

    Equal predictions are ties, broken at random in expectation: where the top k ends inside a group
    of g tied targets, r of them taken uniformly, the expected maximum (as `p_k_random` within the
    group). A ranking that cannot tell targets apart (all predictions equal) scores as a random one,
    and no order of the targets leaks into the metric.
    """
    J = np.asarray(measured, dtype=np.float64).ravel()
    P = np.asarray(predicted, dtype=np.float64).ravel()
    if J.size != P.size:
        raise EstimatorError(f"{J.size} measured scores but {P.size} predictions")
    _check_pk(j_orig, J, k)
    values, group = np.unique(-P, return_inverse=True)  # group 0: the highest prediction
    best, taken = -np.inf, 0
    for g in range(values.size):
        tied = np.sort(J[group == g])
        if taken + tied.size <= k:
            best, taken = max(best, float(tied[-1])), taken + tied.size
            if taken == k:
                break
            continue
        weights = _random_top_k_weights(tied.size, k - taken)  # the partial group: a random subset of it
        best = float(weights @ np.maximum(tied, best))
        break
    return float((j_orig - best) / j_orig)


def p_k_perfect(j_orig: float, measured: npt.ArrayLike, k: int) -> float:
    """p_k of the perfect ranking (by the measured scores themselves): (J_orig - max J) / J_orig."""
    J = np.asarray(measured, dtype=np.float64).ravel()
    _check_pk(j_orig, J, k)
    return float((j_orig - J.max()) / j_orig)


def p_k_random(j_orig: float, measured: npt.ArrayLike, k: int) -> float:
    """Expected p_k of a uniformly random ranking: E[max of J over a random k-subset], exactly.

    With J sorted ascending, the j-th smallest (1-based) is the subset's maximum with probability
    C(j-1, k-1) / C(n, k).
    """
    J = np.sort(np.asarray(measured, dtype=np.float64).ravel())
    _check_pk(j_orig, J, k)
    return float((j_orig - float(_random_top_k_weights(J.size, k) @ J)) / j_orig)


def _random_top_k_weights(n: int, k: int) -> np.ndarray:
    """P(the j-th smallest of n values is the maximum of a uniformly random k-subset) = C(j-1, k-1) / C(n, k)."""
    return np.array([math.comb(j - 1, k - 1) for j in range(1, n + 1)], dtype=np.float64) / math.comb(n, k)


def within_spearman(measured: npt.ArrayLike, predicted: npt.ArrayLike, groups: npt.ArrayLike) -> dict:
    """Spearman correlation within each group (the targets of one base): group -> correlation.

    A group with fewer than 2 targets, a non-finite prediction, or measured or predicted values all
    equal (Spearman undefined) is left out.
    """
    J = np.asarray(measured, dtype=np.float64).ravel()
    P = np.asarray(predicted, dtype=np.float64).ravel()
    G = np.asarray(groups).ravel()
    if not J.size == P.size == G.size:
        raise EstimatorError(f"{J.size} measured scores, {P.size} predictions and {G.size} group labels")
    values = {}
    for g in dict.fromkeys(G.tolist()):
        inside = G == g
        j, p = J[inside], P[inside]
        if j.size >= 2 and np.all(np.isfinite(p)) and np.ptp(j) > 0 and np.ptp(p) > 0:
            values[g] = spearman(j, p)
    return values


def mean_within_spearman(measured: npt.ArrayLike, predicted: npt.ArrayLike, groups: npt.ArrayLike) -> tuple[float, int]:
    """`within_spearman` averaged over groups: (mean, number of groups averaged); (nan, 0) if none is defined."""
    values = list(within_spearman(measured, predicted, groups).values())
    return (float(np.mean(values)), len(values)) if values else (math.nan, 0)


def group_bootstrap_interval(values: npt.ArrayLike, statistic=None, level: float = 0.95, draws: int = 4000,
                             seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap interval of `statistic` over independent groups (bases, neighbourhoods).

    `values` holds one row per group: a number, or a vector of numbers that `statistic` combines;
    `statistic` maps an array of resampled rows to a number, the mean of the first axis by default.
    The groups are what repeats independently, so they are what is resampled; (nan, nan) with fewer
    than 2 groups.
    """
    x = np.asarray(values, dtype=np.float64)
    if x.shape[0] < 2:
        return math.nan, math.nan
    stat = statistic or (lambda a: a.mean(axis=0))
    idx = np.random.default_rng(seed).integers(0, x.shape[0], size=(draws, x.shape[0]))
    boot = np.array([stat(x[i]) for i in idx], dtype=np.float64)
    boot = boot[np.isfinite(boot)]
    if not boot.size:
        return math.nan, math.nan
    tail = 100 * (1 - level) / 2
    return float(np.percentile(boot, tail)), float(np.percentile(boot, 100 - tail))


def interval_coverage(measured: npt.ArrayLike, low: npt.ArrayLike, high: npt.ArrayLike,
                      measured_se: npt.ArrayLike | None = None, z: float = 1.96) -> float:
    """Share of targets whose measured mean lies inside its predicted interval [low, high].

    The measured mean is itself noisy (standard error `measured_se`): with it, each interval is
    widened by z * se on both sides, so a target counts as covered when the interval reaches the
    measured mean's own z-interval. Targets without an interval (nan bounds) are left out; nan if none is left.
    """
    J = np.asarray(measured, dtype=np.float64).ravel()
    lo = np.asarray(low, dtype=np.float64).ravel()
    hi = np.asarray(high, dtype=np.float64).ravel()
    se = np.zeros_like(J) if measured_se is None else np.asarray(measured_se, dtype=np.float64).ravel()
    if not J.size == lo.size == hi.size == se.size:
        raise EstimatorError(f"{J.size} measured scores, {lo.size} lows, {hi.size} highs and {se.size} errors")
    known = ~(np.isnan(lo) | np.isnan(hi) | np.isnan(J))
    if not known.any():
        return math.nan
    widen = z * np.nan_to_num(se[known], nan=0.0)
    inside = (lo[known] - widen <= J[known]) & (J[known] <= hi[known] + widen)
    return float(np.mean(inside))


def _interval_arrays(*arrays: npt.ArrayLike) -> list[np.ndarray]:
    out = [np.asarray(a, dtype=np.float64).ravel() for a in arrays]
    if len({a.size for a in out}) != 1:
        raise EstimatorError("measured, predicted, low, high and se must have one value per target: "
                             + ", ".join(str(a.size) for a in out))
    return out


def _per_target(values: npt.ArrayLike | None, like: np.ndarray) -> np.ndarray:
    """`values` as one float per target of `like` (checked), or zeros when None."""
    return np.zeros_like(like) if values is None else _interval_arrays(values, like)[0]


def needed_stretch(measured: npt.ArrayLike, predicted: npt.ArrayLike, low: npt.ArrayLike, high: npt.ArrayLike,
                   measured_se: npt.ArrayLike | None = None, z: float = 1.96,
                   spread: npt.ArrayLike | None = None) -> npt.NDArray[np.float64]:
    """Per target, the smallest factor c for which [P - c (P - low + s), P + c (high - P + s)] covers it.

    Covered as in `interval_coverage`: the stretched interval reaches the measured mean's own z-interval.
    `spread` s (default 0) widens both sides before the stretch by a per-target measure of how little the
    prediction is to be trusted, e.g. its distance to another estimator's (normalised conformal scores).
    0 when the target is covered already by the prediction itself, inf when the interval has no width
    on the side of the miss (e.g. an estimator certain of a wrong value).
    """
    J, P, lo, hi = _interval_arrays(measured, predicted, low, high)
    se, s = _per_target(measured_se, J), _per_target(spread, J)
    above = J >= P
    excess = np.where(above, J - z * se - P, P - (J + z * se))
    side = np.where(above, hi - P, P - lo) + s
    with np.errstate(divide="ignore", invalid="ignore"):
        need = np.where(excess <= 0, 0.0, np.where(side > 0, excess / side, np.inf))
    return np.where(np.isnan(J) | np.isnan(P) | np.isnan(lo) | np.isnan(hi) | np.isnan(s), np.nan, need)


def conformal_stretch(needed: npt.ArrayLike, level: float = 0.95) -> float:
    """Split-conformal factor from calibration targets' `needed_stretch`: the ceil((n + 1) level)-th smallest.

    Stretching a new, exchangeable target's interval by it covers the target with probability at least
    `level`. inf when there are too few calibration targets for that level, or too many need inf.
    """
    need = np.sort(np.asarray(needed, dtype=np.float64)[~np.isnan(np.asarray(needed, dtype=np.float64))])
    k = math.ceil((need.size + 1) * level)
    return float(need[k - 1]) if 0 < k <= need.size else math.inf


def leave_one_group_out_coverage(measured: npt.ArrayLike, predicted: npt.ArrayLike, low: npt.ArrayLike,
                                 high: npt.ArrayLike, groups: npt.ArrayLike, measured_se: npt.ArrayLike | None = None,
                                 level: float = 0.95, z: float = 1.96,
                                 spread: npt.ArrayLike | None = None) -> tuple[float, float]:
    """Coverage of conformally stretched intervals, each group's factor calibrated on the other groups only.

    Groups are bases: a factor learned on some bases is checked on a base it has not seen, as a user
    would apply it to a new FSM. `spread` as in `needed_stretch`. Returns (share of targets covered, median
    stretched half-width); (nan, nan) with fewer than two groups.
    """
    need = needed_stretch(measured, predicted, low, high, measured_se, z, spread)
    J, _, lo, hi = _interval_arrays(measured, predicted, low, high)
    s = _per_target(spread, J)
    g = np.asarray(groups).ravel()
    if np.unique(g).size < 2:
        return math.nan, math.nan
    covered, widths = [], []
    for group in np.unique(g):
        c = conformal_stretch(need[g != group], level)
        held = (g == group) & ~np.isnan(need)
        covered += list(need[held] <= c)
        base = (hi[held] - lo[held]) / 2 + s[held]
        with np.errstate(invalid="ignore"):
            widths += list(np.where(base > 0, c * base, 0.0))
    return float(np.mean(covered)), float(np.median(widths))


# ---------------------------------------------------------------------------------------------
# Noise ceilings: what a perfect predictor could show against measurements this noisy. A measured
# mean over n runs is the truth plus noise, so even the true means rank the measured ones imperfectly;
# a target such as "Spearman >= 0.85" is reachable only where this ceiling is above it.


def denoised_means(measured: npt.ArrayLike, se: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """A method-of-moments guess at the true means behind noisy measured ones (one group of targets).

    The measured means are shrunk towards their average until their spread is the measured one less
    the noise's: var_true = var(J) - mean(se^2), floored at 0 (then every true mean is the average).
    """
    J, s = _interval_arrays(measured, se)
    if J.size < 2:
        return J.copy()
    var = float(np.var(J, ddof=1))
    true_var = max(0.0, var - float(np.mean(s**2)))
    shrink = math.sqrt(true_var / var) if var > 0 else 0.0
    return J.mean() + shrink * (J - J.mean())


def _remeasured(true: np.ndarray, se: np.ndarray, draws: int, seed: int) -> np.ndarray:
    """`draws` x targets: the true means measured again with the targets' standard errors (normal)."""
    return true + se * np.random.default_rng(seed).standard_normal((draws, true.size))


def noise_ceiling_spearman(measured: npt.ArrayLike, se: npt.ArrayLike, groups: npt.ArrayLike, draws: int = 2000,
                           seed: int = 0, runs_factor: float = 1.0) -> tuple[float, int]:
    """The within-group Spearman (averaged over groups) a predictor of the true means would expect here.

    Per group (the targets of one base), the true means are `denoised_means` and the measurements
    are drawn around them with the targets' standard errors; the ceiling is the mean Spearman of the
    true means with those draws. A group whose true means come out all equal scores 0: no predictor
    ranks pure noise. The groups are those `mean_within_spearman` can average (at least 2 targets,
    measured values not all equal). `runs_factor`: the ceiling were every target measured on that many
    times the runs (the draws' standard errors / sqrt(runs_factor)). Returns (ceiling, groups).
    """
    J, s = _interval_arrays(measured, se)
    G = np.asarray(groups).ravel()
    if G.size != J.size:
        raise EstimatorError(f"{J.size} measured scores and {G.size} group labels")
    values = []
    for g in dict.fromkeys(G.tolist()):
        j, e = J[G == g], np.nan_to_num(s[G == g], nan=0.0)
        if j.size < 2 or not np.ptp(j) > 0:
            continue
        true = denoised_means(j, e)
        if np.ptp(true) == 0:
            values.append(0.0)
            continue
        again = _remeasured(true, e / math.sqrt(runs_factor), draws, seed)
        values.append(float(np.mean(spearman_rows(again, np.broadcast_to(true, again.shape)))))
    return (float(np.mean(values)), len(values)) if values else (math.nan, 0)


def spearman_rows(a: npt.ArrayLike, b: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Spearman of each row of `a` with the same row of `b`, vectorised (ties get mean ranks); nan where a row is
    constant."""
    from scipy import stats

    ra, rb = stats.rankdata(a, axis=1), stats.rankdata(b, axis=1)
    ra, rb = ra - ra.mean(axis=1, keepdims=True), rb - rb.mean(axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return (ra * rb).sum(axis=1) / np.sqrt((ra**2).sum(axis=1) * (rb**2).sum(axis=1))


def p_k_noise_ceiling(j_orig: float, measured: npt.ArrayLike, se: npt.ArrayLike, k: int, draws: int = 2000,
                      seed: int = 0) -> tuple[float, float, float]:
    """(random, oracle, perfect): the expected p_k of three rankings when the neighbourhood is measured again.

    The true means are `denoised_means`; every draw measures them again with the targets' standard
    errors. The oracle ranks by the true means; the perfect ranking by the draw itself, so its best
    is the luckiest measurement (the max of noisy means overshoots the best true mean). The oracle's
    share of the way from random to perfect is the most any estimator can expect on the p_k scale.
    """
    J, s = _interval_arrays(measured, se)
    _check_pk(j_orig, J, k)
    true = denoised_means(J, np.nan_to_num(s, nan=0.0))
    again = _remeasured(true, np.nan_to_num(s, nan=0.0), draws, seed)
    top = np.argsort(-true, kind="stable")[:k]
    random_best = np.sort(again, axis=1) @ _random_top_k_weights(J.size, k)
    return tuple(float(np.mean((j_orig - best) / j_orig))
                 for best in (random_best, again[:, top].max(axis=1), again.max(axis=1)))
