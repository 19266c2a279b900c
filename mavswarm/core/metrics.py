"""Scoring: distances to the true spill, fraction within the arrival radius, time to 90%.

Metrics read the true spill position; the decision code never calls them.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from mavswarm.core.kth import kth_smallest
from mavswarm.core.world import true_distance_m

NEVER = -1


def round_metrics(
    pos_m: np.ndarray, spill_m: np.ndarray, radius_m: float, present: np.ndarray | None = None
) -> dict[str, np.ndarray]:
    """Per run (R,): mean and median true distance, fraction of agents within radius_m.

    With `present` (R,N), only those agents count (live missions with lost vehicles).
    """
    return distance_metrics(true_distance_m(pos_m, spill_m), radius_m, present)


def distance_metrics(
    d: np.ndarray, radius_m: float, present: np.ndarray | None = None
) -> dict[str, np.ndarray]:
    """`round_metrics` from true distances d (R,N)."""
    d = np.ascontiguousarray(d, dtype=np.float64)
    mask = np.ones(d.shape, dtype=np.bool_) if present is None else \
        np.ascontiguousarray(present, dtype=np.bool_)
    mean, median, within = _distance_metrics(d, float(radius_m), mask)
    return {"mean_m": mean, "median_m": median, "within": within}


@njit(cache=True)
def _distance_metrics(d, radius, present):
    R = d.shape[0]
    mean, median, within = np.empty(R), np.empty(R), np.empty(R)
    for r in range(R):
        mean[r], median[r], within[r] = run_metrics(d[r][present[r]], radius)
    return mean, median, within


@njit(cache=True)
def run_metrics(d: np.ndarray, radius: float) -> tuple[float, float, float]:
    """Mean and median of distances d (NaN if empty), fraction within radius; d is reordered."""
    n = d.size
    if n == 0:
        return np.nan, np.nan, 0.0
    total = 0.0
    inside = 0
    for x in d:
        total += x
        inside += x <= radius
    k = n // 2
    hi = kth_smallest(d, k)  # numba's sort is ~15x slower than this on short rows
    lo = hi
    if n % 2 == 0:
        lo = d[0]
        for j in range(1, k):
            lo = max(lo, d[j])
    return total / n, 0.5 * (lo + hi), inside / n


def first_reach(within: np.ndarray, fraction: float) -> np.ndarray:
    """First round index t (axis 0 of within (T+1, R)) with within >= fraction, else NEVER."""
    hit = within >= fraction
    first = np.argmax(hit, axis=0)
    return np.where(hit.any(axis=0), first, NEVER)
