"""95% confidence intervals: Student t for means, exact order statistics for medians,
Wilson score for proportions."""

from __future__ import annotations

import math

import numpy as np
from scipy.special import ndtri, stdtrit

try:  # the very ufuncs scipy.stats.binom calls, without importing scipy.stats (~1 s of CPU)
    from scipy.special._ufuncs import _binom_cdf, _binom_ppf
except ImportError:  # a scipy that moved them: the public (slower to import) route
    from scipy.stats import binom as _binom

    def _binom_cdf(k: float, n: int, p: float) -> float:
        return float(_binom.cdf(k, n, p))

    def _binom_ppf(q: float, n: int, p: float) -> float:
        return float(_binom.ppf(q, n, p))

LEVEL = 0.95
_Z = float(ndtri(0.5 + LEVEL / 2))  # = scipy.stats.norm.ppf


def mean_ci(x: np.ndarray) -> tuple[float, float, float]:
    """Mean and its t interval (mean +- t_{n-1} s / sqrt(n)); NaN bounds for n < 2."""
    x = np.asarray(x, dtype=float)
    n = x.size
    if n == 0:
        return (math.nan, math.nan, math.nan)
    m = float(x.mean())
    if n < 2:
        return (m, math.nan, math.nan)
    half = float(stdtrit(n - 1, 0.5 + LEVEL / 2) * x.std(ddof=1) / math.sqrt(n))  # t.ppf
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
    l = median_rank(n)
    if l < 1:
        return (med, float(x[0]), float(x[-1]))
    return (med, float(x[l - 1]), float(x[n - l]))


def median_rank(n: int) -> int:
    """Rank l of the median's interval for n values: the 2.5% quantile of B ~ Binomial(n,
    1/2), lowered until 2 P(B <= l-1) <= 1 - LEVEL (0: no such interval, n < 6)."""
    l = int(_binom_ppf((1 - LEVEL) / 2, n, 0.5))  # = scipy.stats.binom.ppf
    while l > 0 and _binom_cdf(l - 1, n, 0.5) * 2 > 1 - LEVEL:
        l -= 1
    return l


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
