"""The offline engine's world step, compiled in one pass: each agent's true distance to the
spill, its reading d_hat = d + sigma * e, and the round's metrics per run (mean and median
true distance, fraction within the arrival radius). The decision path never imports it."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from mavswarm.core.metrics import run_metrics
from mavswarm.core.par import use_parallel


def observe(pos_m: np.ndarray, spill_m: tuple[float, float], sigma_m: float,
            noise: np.ndarray | None, radius_m: float) -> tuple[np.ndarray, dict]:
    """Readings (R,N) of positions (R,N,2) with unit noise (R,N) (None: sigma 0), and the
    metrics dict of `metrics.distance_metrics` for the true distances."""
    pos_m = np.ascontiguousarray(pos_m, dtype=np.float64)
    R, N = pos_m.shape[:2]
    e = np.zeros((R, N), np.float32) if noise is None else noise
    kernel = _observe_parallel if use_parallel(R, N, 0.5) else _observe_serial
    d_hat, mean, median, within = kernel(pos_m, float(spill_m[0]), float(spill_m[1]),
                                         float(sigma_m), e, float(radius_m))
    return d_hat, {"mean_m": mean, "median_m": median, "within": within}


@njit(cache=True)
def _observe_serial(pos, sx, sy, sigma, noise, radius):
    R, N = pos.shape[:2]
    d_hat, d = np.empty((R, N)), np.empty(N)
    mean, median, within = np.empty(R), np.empty(R), np.empty(R)
    for r in range(R):
        mean[r], median[r], within[r] = _observe_run(pos[r], sx, sy, sigma, noise[r], radius,
                                                     d_hat[r], d)
    return d_hat, mean, median, within


@njit(parallel=True, cache=True)
def _observe_parallel(pos, sx, sy, sigma, noise, radius):
    R, N = pos.shape[:2]
    d_hat = np.empty((R, N))
    mean, median, within = np.empty(R), np.empty(R), np.empty(R)
    for r in prange(R):
        mean[r], median[r], within[r] = _observe_run(pos[r], sx, sy, sigma, noise[r], radius,
                                                     d_hat[r], np.empty(N))
    return d_hat, mean, median, within


@njit(cache=True)
def _observe_run(pos, sx, sy, sigma, noise, radius, d_hat, d):
    for i in range(d.size):
        dx, dy = pos[i, 0] - sx, pos[i, 1] - sy
        d[i] = np.sqrt(dx * dx + dy * dy)
        d_hat[i] = d[i] + sigma * noise[i]
    return run_metrics(d, radius)
