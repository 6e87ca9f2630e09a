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
    negative = an improvement was found. Ties in the predictions keep the targets' order."""
    J = np.asarray(measured, dtype=np.float64).ravel()
    P = np.asarray(predicted, dtype=np.float64).ravel()
    if J.size != P.size:
        raise EstimatorError(f"{J.size} measured scores but {P.size} predictions")
    _check_pk(j_orig, J, k)
    top = np.argsort(-P, kind="stable")[:k]
    return float((j_orig - J[top].max()) / j_orig)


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
    n = J.size
    prob = np.array([math.comb(j - 1, k - 1) for j in range(1, n + 1)], dtype=np.float64) / math.comb(n, k)
    return float((j_orig - float(prob @ J)) / j_orig)


def mean_within_spearman(measured: npt.ArrayLike, predicted: npt.ArrayLike, groups: npt.ArrayLike) -> tuple[float, int]:
    """Spearman correlation within each group (the targets of one base), averaged over groups.

    Returns (mean, number of groups averaged). A group with fewer than 2 targets, a non-finite
    prediction, or measured or predicted values all equal (Spearman undefined) is left out; (nan, 0)
    if none is left.
    """
    J = np.asarray(measured, dtype=np.float64).ravel()
    P = np.asarray(predicted, dtype=np.float64).ravel()
    G = np.asarray(groups).ravel()
    if not J.size == P.size == G.size:
        raise EstimatorError(f"{J.size} measured scores, {P.size} predictions and {G.size} group labels")
    values = []
    for g in dict.fromkeys(G.tolist()):
        inside = G == g
        j, p = J[inside], P[inside]
        if j.size >= 2 and np.all(np.isfinite(p)) and np.ptp(j) > 0 and np.ptp(p) > 0:
            values.append(spearman(j, p))
    return (float(np.mean(values)), len(values)) if values else (math.nan, 0)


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
