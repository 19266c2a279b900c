"""95% confidence intervals: Student t for means, exact order statistics for medians,
Wilson score for proportions."""

from __future__ import annotations

import math

import numpy as np
from scipy import stats

LEVEL = 0.95
_Z = float(stats.norm.ppf(0.5 + LEVEL / 2))


def mean_ci(x: np.ndarray) -> tuple[float, float, float]:
    """Mean and its t interval (mean +- t_{n-1} s / sqrt(n)); NaN bounds for n < 2."""
    x = np.asarray(x, dtype=float)
    n = x.size
    if n == 0:
        return (math.nan, math.nan, math.nan)
    m = float(x.mean())
    if n < 2:
        return (m, math.nan, math.nan)
    half = float(stats.t.ppf(0.5 + LEVEL / 2, n - 1) * x.std(ddof=1) / math.sqrt(n))
    return (m, m - half, m + half)


def median_ci(x: np.ndarray) -> tuple[float, float, float]:
    """Median and its distribution-free interval [x_(l), x_(n+1-l)] from Binomial(n, 1/2).

    Coverage is at least 95% (exact for continuous data); +inf values (never reached) are
    ordered last, so a bound can be +inf. With n < 6 no such l exists: min and max are given.
    """
    x = np.sort(np.asarray(x, dtype=float))
    n = x.size
    if n == 0:
        return (math.nan, math.nan, math.nan)
    med = float(np.median(x)) if np.isfinite(x).all() else _median_with_inf(x)
    l = int(stats.binom.ppf((1 - LEVEL) / 2, n, 0.5))  # P(B <= l-1) <= 2.5%
    while l > 0 and stats.binom.cdf(l - 1, n, 0.5) * 2 > 1 - LEVEL:
        l -= 1
    if l < 1:
        return (med, float(x[0]), float(x[-1]))
    return (med, float(x[l - 1]), float(x[n - l]))


def _median_with_inf(x: np.ndarray) -> float:
    n = x.size
    lo, hi = x[(n - 1) // 2], x[n // 2]
    return float(hi) if np.isinf(hi) else float(0.5 * (lo + hi))


def wilson_ci(successes: int, n: int) -> tuple[float, float, float]:
    """Proportion and its Wilson score interval."""
    if n == 0:
        return (math.nan, math.nan, math.nan)
    p = successes / n
    z2 = _Z * _Z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = _Z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    return (p, max(0.0, centre - half), min(1.0, centre + half))
