"""Random selections the schemes make, compiled: budget subsets and Floyd's sampling."""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(parallel=True, cache=True)
def random_subset(eligible: np.ndarray, keys: np.ndarray, m: int) -> np.ndarray:
    """(R,N) mask of the m eligible agents with the smallest keys (all eligible if fewer)."""
    R, N = eligible.shape
    out = np.zeros((R, N), dtype=np.bool_)
    for r in prange(R):
        _subset_run(eligible[r], keys[r], m, out[r])
    return out


@njit(cache=True)
def _subset_run(eligible, keys, m, out):
    idx = np.flatnonzero(eligible)
    if idx.size <= m:
        out[idx] = True
        return
    order = np.argsort(keys[idx], kind="mergesort")
    out[idx[order[:m]]] = True


@njit(cache=True, inline="always")
def floyd_pick(u: float, pool: int, k: int, s: int, mark: np.ndarray) -> int:
    """Step s of Floyd's k-of-`pool` sampling from one uniform: j = pool - k + s, draw t
    uniform in [0, j]; take t, or j if t was taken. `mark` (pool,) records what is taken."""
    j = pool - k + s
    t = min(int(u * (j + 1)), j)  # the min guards u * (j + 1) rounding up to j + 1
    m = j if mark[t] else t
    mark[m] = True
    return m


@njit(cache=True)
def floyd_sample(u: np.ndarray, pool: int) -> np.ndarray:
    """k distinct values from range(pool) per row of uniforms u (..., k): Floyd's algorithm."""
    flat = u.reshape(-1, u.shape[-1])
    k = flat.shape[1]
    out = np.empty(flat.shape, dtype=np.int64)
    mark = np.zeros(max(pool, 1), dtype=np.bool_)
    for n in range(flat.shape[0]):
        for s in range(k):
            out[n, s] = floyd_pick(flat[n, s], pool, k, s, mark)
        for s in range(k):
            mark[out[n, s]] = False
    return out.reshape(u.shape)
