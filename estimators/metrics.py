"""How the thesis scores estimators (estimators.md section 4): NSE, Pearson, Spearman, p_k(N)."""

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
