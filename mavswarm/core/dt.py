"""The digital-twin exchange, compiled: uplinks to the twins, the edge server's global best,
downlinks of the next move (2 transmissions per served agent)."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from mavswarm.core.channel import leg_tries
from mavswarm.core.par import use_parallel

TX_PER_DT_AGENT = 2


def dt_exchange(pos: np.ndarray, d_hat: np.ndarray, rep_d: np.ndarray, rep_pos: np.ndarray,
                served: np.ndarray, u: np.ndarray, lossy: bool, keeps: np.ndarray) -> tuple:
    """Each served agent uplinks (arrives if u[..., 0] < keeps[-1]) and is downlinked its move
    (u[..., 1] < keeps[-1]), each leg taking `channel.leg_tries` transmissions (one without
    loss); every twin knows the best report held after the uplinks.

    Returns heard_d (R,N), heard_pos (R,N,2), fresh (R,N), move (R,N), tx (R,).
    """
    kernel = _dt_exchange_parallel if use_parallel(*d_hat.shape) else _dt_exchange_serial
    return kernel(pos, d_hat, rep_d, rep_pos, served, u, lossy, keeps)


@njit(cache=True)
def _dt_exchange_serial(pos, d_hat, rep_d, rep_pos, served, u, lossy, keeps):
    R, N = rep_d.shape
    heard_d = np.empty((R, N))
    heard_pos = np.empty((R, N, 2))
    fresh = np.empty((R, N), dtype=np.bool_)
    move = np.empty((R, N), dtype=np.bool_)
    tx = np.empty(R, dtype=np.int64)
    for r in range(R):
        ur = u[r] if lossy else u[0]
        tx[r] = _dt_run(pos[r], d_hat[r], rep_d[r], rep_pos[r], served[r], ur, lossy, keeps,
                        heard_d[r], heard_pos[r], fresh[r], move[r])
    return heard_d, heard_pos, fresh, move, tx


@njit(parallel=True, cache=True)
def _dt_exchange_parallel(pos, d_hat, rep_d, rep_pos, served, u, lossy, keeps):
    R, N = rep_d.shape
    heard_d = np.empty((R, N))
    heard_pos = np.empty((R, N, 2))
    fresh = np.empty((R, N), dtype=np.bool_)
    move = np.empty((R, N), dtype=np.bool_)
    tx = np.empty(R, dtype=np.int64)
    for r in prange(R):
        ur = u[r] if lossy else u[0]
        tx[r] = _dt_run(pos[r], d_hat[r], rep_d[r], rep_pos[r], served[r], ur, lossy, keeps,
                        heard_d[r], heard_pos[r], fresh[r], move[r])
    return heard_d, heard_pos, fresh, move, tx


@njit(cache=True)
def _dt_run(pos, d_hat, rep_d, rep_pos, served, u, lossy, keeps, heard_d, heard_pos, fresh,
            move):
    """One run of `dt_exchange`; returns its transmissions."""
    bd, bx, by = np.inf, 0.0, 0.0
    tx = 0
    keep = keeps[keeps.size - 1]
    for i in range(d_hat.size):
        s = served[i]
        up = s and (not lossy or u[i, 0] < keep)
        fresh[i] = up
        move[i] = up and (not lossy or u[i, 1] < keep)
        if s:
            tx += leg_tries(u[i, 0], keeps) + leg_tries(u[i, 1], keeps) if lossy else \
                TX_PER_DT_AGENT
        if up:
            d, x, y = d_hat[i], pos[i, 0], pos[i, 1]
        else:
            d, x, y = rep_d[i], rep_pos[i, 0], rep_pos[i, 1]
        if d < bd:
            bd, bx, by = d, x, y
    heard_d[:] = bd
    heard_pos[:, 0] = bx
    heard_pos[:, 1] = by
    return tx
