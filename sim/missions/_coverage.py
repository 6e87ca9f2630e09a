"""Coverage geometry of the Chocolate objectives, compiled (numba): they are evaluated at every step.

- `mean_capped_distance`: the weighted mean, over fixed quadrature points, of the distance to the
  nearest of some robots, capped (CFA's E[d], SPC's d_A and d_P). ARGoS draws fresh random points
  at the end of the run; a fixed midpoint rule computes the same expectation with a smaller error
  (docs/missions.md gives both errors).
- `union_area_in_disc`: the exact area of a union of equal discs inside a centred disc (LCN), by
  Green's theorem over the boundary arcs, where ARGoS counts Monte Carlo points.
- `components`: the connected components of "closer than `link`", labelled as ARGoS's LCN loop
  functions label them (the robot order, lowest unlabelled robot first).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numba import njit

_TWO_PI = 2.0 * math.pi


@njit(cache=True)
def mean_capped_distance(px, py, weights, rx, ry, cap):
    """sum_k weights[k] * min(cap, min_j |p_k - r_j|); every point gets `cap` when there is no robot."""
    total = 0.0
    cap2 = cap * cap
    for k in range(px.shape[0]):
        best = cap2
        for j in range(rx.shape[0]):
            dx = px[k] - rx[j]
            dy = py[k] - ry[j]
            d2 = dx * dx + dy * dy
            if d2 < best:
                best = d2
        total += weights[k] * math.sqrt(best)
    return total


@njit(cache=True)
def _merge(starts, ends, n):
    """Merge n angle intervals within [0, 2 pi] in place; returns how many remain (sorted, disjoint)."""
    if n == 0:
        return 0
    order = np.argsort(starts[:n])
    s = starts[:n][order].copy()
    e = ends[:n][order].copy()
    m = 0
    starts[0] = s[0]
    ends[0] = e[0]
    for k in range(1, n):
        if s[k] <= ends[m]:
            if e[k] > ends[m]:
                ends[m] = e[k]
        else:
            m += 1
            starts[m] = s[k]
            ends[m] = e[k]
    return m + 1


@njit(cache=True)
def _add(starts, ends, n, centre, half):
    """Append the interval centre +- half (half in [0, pi]), split at 0 / 2 pi; returns the new count."""
    if half >= math.pi:
        starts[n] = 0.0
        ends[n] = _TWO_PI
        return n + 1
    a = (centre - half) % _TWO_PI
    b = a + 2.0 * half
    if b <= _TWO_PI:
        starts[n] = a
        ends[n] = b
        return n + 1
    starts[n] = a
    ends[n] = _TWO_PI
    starts[n + 1] = 0.0
    ends[n + 1] = b - _TWO_PI
    return n + 2


@njit(cache=True)
def _arc(cx, cy, r, t1, t2):
    """(1/2) of the integral of x dy - y dx along the circle (cx, cy, r), counter-clockwise from t1 to t2."""
    return 0.5 * (r * r * (t2 - t1) + r * cx * (math.sin(t2) - math.sin(t1)) - r * cy * (math.cos(t2) - math.cos(t1)))


@njit(cache=True)
def union_area_in_disc(cx, cy, r, big):
    """Exact area of (union of the discs of radius r at (cx, cy)) within the disc of radius `big` at the origin.

    The region's boundary is the arcs of the small circles that no other disc covers and that lie in
    the big disc, and the arcs of the big circle that some small disc covers; Green's theorem sums
    them. Identical centres count once (the lower index's circle is kept).
    """
    n = cx.shape[0]
    starts = np.empty(2 * n + 4)
    ends = np.empty(2 * n + 4)
    area = 0.0
    for i in range(n):
        m = 0
        whole = False
        for j in range(n):
            if j == i:
                continue
            dx = cx[j] - cx[i]
            dy = cy[j] - cy[i]
            d = math.sqrt(dx * dx + dy * dy)
            if d >= 2.0 * r:
                continue
            if d == 0.0:
                if j < i:
                    whole = True
                    break
                continue
            m = _add(starts, ends, m, math.atan2(dy, dx), math.acos(d / (2.0 * r)))
        if whole:
            continue
        rho = math.sqrt(cx[i] * cx[i] + cy[i] * cy[i])
        if rho + r > big:  # part of circle i lies outside the big disc: exclude it
            if rho - r >= big or rho + big <= r:
                continue
            k = (big * big - rho * rho - r * r) / (2.0 * rho * r)
            if k < 1.0:
                m = _add(starts, ends, m, math.atan2(cy[i], cx[i]), math.acos(max(k, -1.0)))
        m = _merge(starts, ends, m)
        previous = 0.0
        for q in range(m):
            if starts[q] > previous:
                area += _arc(cx[i], cy[i], r, previous, starts[q])
            previous = max(previous, ends[q])
        if previous < _TWO_PI:
            area += _arc(cx[i], cy[i], r, previous, _TWO_PI)
    # the big circle's arcs inside some small disc
    m = 0
    for j in range(n):
        rho = math.sqrt(cx[j] * cx[j] + cy[j] * cy[j])
        if rho == 0.0:
            if r >= big:
                m = _add(starts, ends, m, 0.0, math.pi)
            continue
        k = (big * big + rho * rho - r * r) / (2.0 * big * rho)
        if k < 1.0:
            m = _add(starts, ends, m, math.atan2(cy[j], cx[j]), math.acos(max(k, -1.0)))
    m = _merge(starts, ends, m)
    for q in range(m):
        area += _arc(0.0, 0.0, big, starts[q], ends[q])
    return area


@njit(cache=True)
def components(x, y, link):
    """Component labels 1..k of the graph "centres closer than `link`", numbered as ARGoS's LCN does:
    the lowest-index robot without a label starts the next component (a depth-first search)."""
    n = x.shape[0]
    labels = np.zeros(n, dtype=np.int64)
    stack = np.empty(n, dtype=np.int64)
    label = 0
    for start in range(n):
        if labels[start] != 0:
            continue
        label += 1
        labels[start] = label
        top = 0
        stack[0] = start
        while top >= 0:
            i = stack[top]
            top -= 1
            for j in range(n):
                if labels[j] == 0 and math.sqrt((x[i] - x[j]) ** 2 + (y[i] - y[j]) ** 2) < link:
                    labels[j] = label
                    top += 1
                    stack[top] = j
    return labels


def largest_component(labels: npt.NDArray[np.int64]) -> npt.NDArray[np.bool_]:
    """Members of the largest component; on a tie the lowest label wins (ARGoS keeps the first maximum)."""
    counts = np.bincount(labels)
    return labels == int(np.argmax(counts[1:]) + 1)
