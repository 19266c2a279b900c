"""The D2D exchange, compiled: each present agent inquires every present j != i within r.

Exact at any size without enumerating pairs. Per run, the present agents go into a cell
list (square cells of side r / 1.5, so every neighbour lies within 2 cells; the side
doubles if the swarm's extent would need more than ~4 cells per agent). Agents within a
cell are sorted by reading and each cell keeps the bounding box of its points. For agent i
and a cell of the 5 x 5 around its own:
- the whole box is farther than r: skipped;
- the whole box is within r ("certain"): all its agents count as inquiries at once, and the
  best reading heard is the cell's first (the first that arrives, with loss);
- otherwise its agents are checked one by one.
A converged swarm therefore costs O(cells), not O(N^2). The box tests use the same
float64 squared distances as the point tests, so both decide a pair at the radius alike.

Per agent only the best reading heard and the inquiry count are kept (2 transmissions per
inquiry, exact integers). With loss, inquiry (i, j) of round t arrives if
pair_uniform(channel key, t, i, j) < P(both legs arrive) (see `channel.keep_probability`),
a pure function of the pair, so the search may skip pairs that could not improve the best.
A per-round budget (at most DENSE_MAX_AGENTS agents) serves the inquiries with the smallest
pair_uniform(budget key, t, i, j): a uniformly random subset of the right size.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from mavswarm.core.channel import keep_probability
from mavswarm.core.rng import pair_uniform

TX_PER_D2D_INQUIRY = 2
DENSE_MAX_AGENTS = 400
CELL_PER_RADIUS = 1.5  # r / side: not an integer, so rounding never moves a pair 3 cells apart


@njit(parallel=True, cache=True)
def d2d_exchange(pos, d_hat, present, radius, loss, edge_loss, lossy, chan_keys, t, cap,
                 budget_keys):
    """Heard best (R,N) (+inf if none), heard_pos (R,N,2), fresh, move (R,N), tx (R,).

    cap < 0: no per-round budget; otherwise at most cap inquiries per run are served.
    """
    R, N = d_hat.shape
    heard_d = np.full((R, N), np.inf)
    heard_pos = pos.copy()
    tx = np.zeros(R, dtype=np.int64)
    for r in prange(R):
        if cap >= 0:
            inq = _budget_run(pos[r], d_hat[r], present[r], radius, loss, edge_loss, lossy,
                              chan_keys[r], t, cap, budget_keys[r], heard_d[r], heard_pos[r])
        else:
            inq = _cells_run(pos[r], d_hat[r], present[r], radius, loss, edge_loss, lossy,
                             chan_keys[r], t, heard_d[r], heard_pos[r])
        tx[r] = TX_PER_D2D_INQUIRY * inq
    return heard_d, heard_pos, present.copy(), present.copy(), tx


@njit(cache=True)
def _cells_run(pos, d_hat, present, radius, loss, edge_loss, lossy, key, t, heard_d,
               heard_pos):
    """One run of the cell search; fills heard_d/heard_pos, returns the inquiries made."""
    N = d_hat.size
    idx = np.empty(N, dtype=np.int64)
    m = 0
    x0 = y0 = np.inf
    x1 = y1 = -np.inf
    for i in range(N):
        x, y = pos[i, 0], pos[i, 1]
        if present[i] and np.isfinite(x) and np.isfinite(y):
            idx[m] = i
            m += 1
            x0, x1, y0, y1 = min(x0, x), max(x1, x), min(y0, y), max(y1, y)
    if m < 2:
        return 0
    idx = idx[:m]
    side = radius / CELL_PER_RADIUS
    gx, gy = int((x1 - x0) / side) + 1, int((y1 - y0) / side) + 1
    while gx * gy > 4 * m + 64:
        side *= 2.0
        gx, gy = int((x1 - x0) / side) + 1, int((y1 - y0) / side) + 1
    reach = int(math.floor(radius / side + 1e-9)) + 1
    ncell = gx * gy
    cell_of = np.empty(m, dtype=np.int64)
    count = np.zeros(ncell + 1, dtype=np.int64)
    for n in range(m):
        i = idx[n]
        cx = min(int((pos[i, 0] - x0) / side), gx - 1)
        cy = min(int((pos[i, 1] - y0) / side), gy - 1)
        cell_of[n] = cx * gy + cy
        count[cell_of[n] + 1] += 1
    start = np.cumsum(count)  # start[c] .. start[c + 1]: cell c's slice of the sorted arrays
    fill = start[:-1].copy()
    by_reading = np.argsort(d_hat[idx], kind="mergesort")
    sx, sy, sd = np.empty(m), np.empty(m), np.empty(m)
    sid = np.empty(m, dtype=np.int64)
    for n in by_reading:  # counting sort by cell, stable: each cell ascends in reading
        c = cell_of[n]
        k = fill[c]
        fill[c] += 1
        i = idx[n]
        sx[k], sy[k], sd[k], sid[k] = pos[i, 0], pos[i, 1], d_hat[i], i
    bx0, bx1 = np.full(ncell, np.inf), np.full(ncell, -np.inf)
    by0, by1 = np.full(ncell, np.inf), np.full(ncell, -np.inf)
    for c in range(ncell):
        for k in range(start[c], start[c + 1]):
            bx0[c], bx1[c] = min(bx0[c], sx[k]), max(bx1[c], sx[k])
            by0[c], by1[c] = min(by0[c], sy[k]), max(by1[c], sy[k])
    r2 = radius * radius
    inquiries = 0
    for c in range(ncell):
        cx, cy = c // gy, c % gy
        for a in range(start[c], start[c + 1]):
            x, y = sx[a], sy[a]
            me = sid[a]
            best, src = np.inf, -1
            for ox in range(max(cx - reach, 0), min(cx + reach, gx - 1) + 1):
                for oy in range(max(cy - reach, 0), min(cy + reach, gy - 1) + 1):
                    b = ox * gy + oy
                    lo, hi = start[b], start[b + 1]
                    if lo == hi:
                        continue
                    nx = max(bx0[b] - x, 0.0, x - bx1[b])
                    ny = max(by0[b] - y, 0.0, y - by1[b])
                    if nx * nx + ny * ny > r2:
                        continue
                    fx, fy = max(x - bx0[b], bx1[b] - x), max(y - by0[b], by1[b] - y)
                    if fx * fx + fy * fy <= r2:  # certain: the whole cell is within r
                        inquiries += hi - lo - (1 if b == c else 0)
                        for k in range(lo, hi):
                            if k == a:
                                continue
                            if sd[k] >= best:
                                break
                            if lossy:
                                dx, dy = sx[k] - x, sy[k] - y
                                keep = keep_probability(loss, edge_loss, dx * dx + dy * dy,
                                                        radius, 2)
                                if not pair_uniform(key, t, me, sid[k]) < keep:
                                    continue
                            best, src = sd[k], sid[k]
                            break
                        continue
                    for k in range(lo, hi):
                        if k == a:
                            continue
                        dx, dy = sx[k] - x, sy[k] - y
                        d2 = dx * dx + dy * dy
                        if d2 <= r2:
                            inquiries += 1
                            if sd[k] < best and (not lossy or pair_uniform(key, t, me, sid[k])
                                                 < keep_probability(loss, edge_loss, d2,
                                                                    radius, 2)):
                                best, src = sd[k], sid[k]
            if src >= 0:
                heard_d[me] = best
                heard_pos[me, 0], heard_pos[me, 1] = pos[src, 0], pos[src, 1]
    return inquiries


@njit(cache=True)
def _budget_run(pos, d_hat, present, radius, loss, edge_loss, lossy, key, t, cap,
                budget_key, heard_d, heard_pos):
    """One run with a per-round budget: every pair within r, at most `cap` of them served."""
    N = d_hat.size
    r2 = radius * radius
    n_pairs = 0
    for i in range(N):
        for j in range(N):
            if i != j and present[i] and present[j]:
                dx, dy = pos[j, 0] - pos[i, 0], pos[j, 1] - pos[i, 1]
                if dx * dx + dy * dy <= r2:
                    n_pairs += 1
    pi = np.empty(n_pairs, dtype=np.int64)
    pj = np.empty(n_pairs, dtype=np.int64)
    keys = np.empty(n_pairs)
    n = 0
    for i in range(N):
        for j in range(N):
            if i != j and present[i] and present[j]:
                dx, dy = pos[j, 0] - pos[i, 0], pos[j, 1] - pos[i, 1]
                if dx * dx + dy * dy <= r2:
                    pi[n], pj[n] = i, j
                    keys[n] = pair_uniform(budget_key, t, i, j)
                    n += 1
    served = np.arange(n_pairs)
    if n_pairs > cap:
        served = np.argsort(keys, kind="mergesort")[:cap]
    for n in served:
        i, j = pi[n], pj[n]
        if lossy:
            dx, dy = pos[j, 0] - pos[i, 0], pos[j, 1] - pos[i, 1]
            if not pair_uniform(key, t, i, j) < keep_probability(loss, edge_loss,
                                                                 dx * dx + dy * dy, radius, 2):
                continue
        if d_hat[j] < heard_d[i]:
            heard_d[i] = d_hat[j]
            heard_pos[i, 0], heard_pos[i, 1] = pos[j, 0], pos[j, 1]
    return served.size
