"""The cellular base-station exchange, compiled: each asking agent inquires k distinct random
other present agents (Floyd's sampling), 4 transmissions per inquiry."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from mavswarm.core.par import use_parallel
from mavswarm.core.sampling import floyd_pick

TX_PER_BS_INQUIRY = 4


def bs_exchange(pos: np.ndarray, d_hat: np.ndarray, present: np.ndarray, asking: np.ndarray,
                k_run: np.ndarray, u_pick: np.ndarray, u_chan: np.ndarray, lossy: bool,
                keep: float) -> tuple:
    """Run r's asking agents inquire k_run[r] others each (all of them if k_run[r] >= the
    present others; u_pick[r, i, s] drives pick s, otherwise unused); an inquiry delivers
    if u_chan[r, i, s] < keep (lossy only).

    Returns heard_d (R,N), heard_pos (R,N,2), fresh (R,N), move (R,N), tx (R,).
    """
    R, N = d_hat.shape
    weight = 0.2 * max(int(k_run.max(initial=1)), 1)
    kernel = _bs_exchange_parallel if use_parallel(R, N, weight) else _bs_exchange_serial
    return kernel(pos, d_hat, present, asking, k_run, u_pick, u_chan, lossy, keep)


@njit(cache=True)
def _bs_exchange_serial(pos, d_hat, present, asking, k_run, u_pick, u_chan, lossy, keep):
    R, N = d_hat.shape
    heard_d = np.full((R, N), np.inf)
    heard_pos = pos.copy()
    tx = np.zeros(R, dtype=np.int64)
    for r in range(R):
        up = u_pick[r] if u_pick.shape[0] == R else u_pick[0]
        uc = u_chan[r] if lossy else u_chan[0]
        tx[r] = _bs_run(pos[r], d_hat[r], present[r], asking[r], k_run[r], up, uc, lossy,
                        keep, heard_d[r], heard_pos[r])
    return heard_d, heard_pos, present.copy(), present.copy(), tx


@njit(parallel=True, cache=True)
def _bs_exchange_parallel(pos, d_hat, present, asking, k_run, u_pick, u_chan, lossy, keep):
    R, N = d_hat.shape
    heard_d = np.full((R, N), np.inf)
    heard_pos = pos.copy()
    tx = np.zeros(R, dtype=np.int64)
    for r in prange(R):
        up = u_pick[r] if u_pick.shape[0] == R else u_pick[0]
        uc = u_chan[r] if lossy else u_chan[0]
        tx[r] = _bs_run(pos[r], d_hat[r], present[r], asking[r], k_run[r], up, uc, lossy,
                        keep, heard_d[r], heard_pos[r])
    return heard_d, heard_pos, present.copy(), present.copy(), tx


@njit(cache=True)
def _bs_run(pos, d_hat, present, asking, k, u_pick, u_chan, lossy, keep, heard_d, heard_pos):
    """One run of `bs_exchange`; returns its transmissions."""
    N = d_hat.size
    n_p = 0
    for i in range(N):
        n_p += present[i]
    everyone = n_p == N  # the offline case: ranks are agent indices, no index list needed
    plist = np.empty(0, dtype=np.int64) if everyone else np.flatnonzero(present)
    pool = n_p - 1
    k = min(k, pool)
    if k <= 0:
        return 0
    full = k == pool
    all_ask = full and not lossy
    for rank in range(n_p if all_ask else 0):
        all_ask = all_ask and asking[rank if everyone else plist[rank]]
    if all_ask:  # full exchange without loss: the best of the others
        b1 = b2 = -1
        for rank in range(n_p):
            i = rank if everyone else plist[rank]
            if b1 < 0 or d_hat[i] < d_hat[b1]:
                b1, b2 = i, b1
            elif b2 < 0 or d_hat[i] < d_hat[b2]:
                b2 = i
        for rank in range(n_p):
            i = rank if everyone else plist[rank]
            j = b2 if i == b1 else b1
            heard_d[i] = d_hat[j]
            heard_pos[i, 0], heard_pos[i, 1] = pos[j, 0], pos[j, 1]
        return TX_PER_BS_INQUIRY * n_p * k
    if everyone and not full and pool <= 64:  # the offline case: picks in a register
        return _bs_bits_run(pos, d_hat, asking, k, u_pick, u_chan, lossy, keep, heard_d,
                            heard_pos)
    mark = np.zeros(pool, dtype=np.bool_)
    chosen = np.empty(k, dtype=np.int64)
    inquiries = 0
    for rank in range(n_p):
        i = rank if everyone else plist[rank]
        if not asking[i]:
            continue
        inquiries += k
        best, src = np.inf, -1
        for s in range(k):
            m = s if full else floyd_pick(u_pick[i, s], pool, k, s, mark)
            chosen[s] = m
            if lossy and not u_chan[i, s] < keep:
                continue
            q = m + 1 if m >= rank else m  # the m-th other present agent
            j = q if everyone else plist[q]
            dj = d_hat[j]
            better = dj < best
            best = dj if better else best
            src = j if better else src
        if not full:
            for s in range(k):
                mark[chosen[s]] = False
        if src >= 0:
            heard_d[i] = best
            heard_pos[i, 0], heard_pos[i, 1] = pos[src, 0], pos[src, 1]
    return TX_PER_BS_INQUIRY * inquiries


@njit(cache=True)
def _bs_bits_run(pos, d_hat, asking, k, u_pick, u_chan, lossy, keep, heard_d, heard_pos):
    """`_bs_run` when every agent is present and the k < N - 1 picks come from at most 64
    others: Floyd's marks are the bits of one integer (same picks, no memory traffic)."""
    N = d_hat.size
    pool = N - 1
    inquiries = 0
    for i in range(N):
        if not asking[i]:
            continue
        inquiries += k
        best, src = np.inf, -1
        taken = np.uint64(0)
        for s in range(k):
            j = pool - k + s  # Floyd's step s, as `sampling.floyd_pick`
            t = min(int(u_pick[i, s] * (j + 1)), j)
            m = j if (taken >> np.uint64(t)) & np.uint64(1) else t
            taken |= np.uint64(1) << np.uint64(m)
            if lossy and not u_chan[i, s] < keep:
                continue
            q = m + 1 if m >= i else m  # the m-th other agent
            dq = d_hat[q]
            better = dq < best
            best = dq if better else best
            src = q if better else src
        if src >= 0:
            heard_d[i] = best
            heard_pos[i, 0], heard_pos[i, 1] = pos[src, 0], pos[src, 1]
    return TX_PER_BS_INQUIRY * inquiries
