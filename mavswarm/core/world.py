"""The world the decision side cannot see: the true spill and the distance sensor.

Only the offline engine (to make readings) and `metrics` (to score) use this module; the
decision path (`pso`, `schemes`, `step`) never imports it.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from mavswarm.core.rng import BatchRng


def true_distance_m(pos_m: np.ndarray, spill_m: np.ndarray) -> np.ndarray:
    """Distance (R,N) from positions (R,N,2) to the spill (2,)."""
    sx, sy = (float(v) for v in spill_m)
    return _distance(np.ascontiguousarray(pos_m, dtype=np.float64), sx, sy)


@njit(parallel=True, cache=True)
def _distance(pos, sx, sy):
    R, N = pos.shape[:2]
    out = np.empty((R, N))
    for r in prange(R):
        for i in range(N):
            dx, dy = pos[r, i, 0] - sx, pos[r, i, 1] - sy
            out[r, i] = np.sqrt(dx * dx + dy * dy)
    return out


def sense(pos_m: np.ndarray, spill_m: np.ndarray, sigma_m: float, rng: BatchRng) -> np.ndarray:
    """The paper's reading d_hat = |p - p_spill| + e, e ~ N(0, sigma^2): (R,N)."""
    return add_noise(true_distance_m(pos_m, spill_m), sigma_m, rng)


def add_noise(d_m: np.ndarray, sigma_m: float, rng: BatchRng) -> np.ndarray:
    """d_hat = d + e, e ~ N(0, sigma^2), for true distances d_m (R,N)."""
    if sigma_m == 0:
        return d_m.copy()
    return d_m + sigma_m * rng.normal("sensor", d_m.shape[1:])


def initial_positions(agents: int, size_m: tuple[float, float], rng: BatchRng) -> np.ndarray:
    """Agents uniform at random on a width x height map: (R,N,2)."""
    return rng.random("init", (agents, 2)) * np.asarray(size_m, dtype=float)
