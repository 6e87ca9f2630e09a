"""Racing: measure candidates on a growing prefix of the common seeds, drop the ones a paired test says are worse.

The test is a one-sided paired t-test on the seeds both FSMs share (common random numbers make
the pairing meaningful): H0 "the candidate is at least as good", dropped when p < alpha. With
zero spread of the differences the sign decides (all equal and negative: p = 0). Racing only
ever drops; a candidate is accepted only after all `--runs` seeds (see optimizer.loop).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

GROWTH = 2.5  # each stage measures about 2.5 times as many seeds as the one before


def race_stages(runs: int, first: int) -> list[int]:
    """Seed counts after each stage: `first`, then x2.5, ending at `runs` (first <= 0 or >= runs: one stage)."""
    if first <= 0 or first >= runs:
        return [runs]
    stages = [first]
    while stages[-1] < runs:
        stages.append(min(runs, math.ceil(stages[-1] * GROWTH)))
    return stages


def paired_worse_p(candidate: npt.ArrayLike, reference: npt.ArrayLike) -> float:
    """One-sided p-value that `candidate` is worse than `reference` on the same seeds (paired t-test)."""
    d = np.asarray(candidate, dtype=np.float64) - np.asarray(reference, dtype=np.float64)
    n = d.size
    if n < 2:
        return 1.0
    mean, sd = float(d.mean()), float(d.std(ddof=1))
    if sd == 0.0:
        return 0.0 if mean < 0 else 1.0
    from scipy.stats import t  # imported on use: the CLI starts faster

    return float(t.cdf(mean / (sd / math.sqrt(n)), n - 1))
