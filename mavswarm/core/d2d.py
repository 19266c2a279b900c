"""The D2D exchange, compiled: each present agent inquires every present j != i within r.

Exact at any size without enumerating pairs. A lossless channel (the paper's D2D) uses the
cell aggregates of `d2d_grid` (cheap where the swarm is dense; a plain pair loop for at most
BRUTE_MAX_AGENTS agents). A lossy one needs a draw per pair, and uses a k-d tree that may
skip pairs which could not improve the best. Per run, the present agents go into a
balanced k-d tree (median splits along the wider side, leaves of <= LEAF_SIZE agents); each
node keeps the bounding box of its agents and holds them in reading order (one sort, then a
stable partition per level). For agent i the tree is walked from the root:
- a node whose box is farther than r is skipped;
- a node whose box lies wholly within r ("certain"): all its agents count as inquiries at
  once, and the best reading heard is the node's first (with loss: the first that arrives);
- a leaf that straddles the radius is checked agent by agent.
A converged swarm therefore costs O(log N) nodes per agent, not O(N), and a half-clustered
one stays cheap because the leaves follow the density. Box tests use the same float64
squared distances as the point tests, so both decide a pair at the radius alike.

Per agent only the best reading heard and the inquiry count are kept (2 transmissions per
inquiry, exact integers). With loss, inquiry (i, j) of round t arrives if
pair_uniform(channel key, t, i, j) < P(both legs arrive) (see `channel.keep_probability`),
a pure function of the pair, so the search may skip pairs that could not improve the best.
A per-round budget serves the inquiries with the smallest pair_uniform(budget key, t, i, j):
a uniformly random subset of the right size (pairs from a cell grid, any swarm size).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from mavswarm.core.channel import keep_probability
from mavswarm.core.d2d_grid import grid_min_run, searchable
from mavswarm.core.kth import kth_smallest
from mavswarm.core.par import use_parallel
from mavswarm.core.rng import pair_uniform

TX_PER_D2D_INQUIRY = 2
LEAF_SIZE = 16
BRUTE_MAX_AGENTS = 128  # below this a plain loop over all pairs beats the tree


def d2d_exchange(pos: np.ndarray, d_hat: np.ndarray, present: np.ndarray, radius: float,
                 loss: float, edge_loss: float, lossy: bool, chan_keys: np.ndarray, t: int,
                 cap: int, budget_keys: np.ndarray) -> tuple:
    """Heard best (R,N) (+inf if none), heard_pos (R,N,2), fresh, move (R,N), tx (R,).

    cap < 0: no per-round budget; otherwise at most cap inquiries per run are served.
    """
    kernel = _d2d_exchange_parallel if use_parallel(*d_hat.shape, 20.0) else \
        _d2d_exchange_serial
    # the tree (lossy) walks agents in reading order; numpy's sort is far faster than numba's
    order = np.argsort(d_hat, axis=1, kind="stable") if lossy and cap < 0 else \
        np.empty((d_hat.shape[0], 0), np.int64)
    return kernel(pos, d_hat, order, present, radius, loss, edge_loss, lossy, chan_keys, t,
                  cap, budget_keys)


@njit(cache=True)
def _d2d_exchange_serial(pos, d_hat, order, present, radius, loss, edge_loss, lossy, chan_keys,
                 t, cap, budget_keys):
    R, N = d_hat.shape
    heard_d = np.full((R, N), np.inf)
    heard_pos = pos.copy()
    tx = np.zeros(R, dtype=np.int64)
    for r in range(R):
        if cap >= 0:
            inq = _budget_run(pos[r], d_hat[r], present[r], radius, loss, edge_loss, lossy,
                              chan_keys[r], t, cap, budget_keys[r], heard_d[r], heard_pos[r])
        else:
            inq = _tree_run(pos[r], d_hat[r], order[r], present[r], radius, loss, edge_loss,
                            lossy, chan_keys[r], t, heard_d[r], heard_pos[r])
        tx[r] = TX_PER_D2D_INQUIRY * inq
    return heard_d, heard_pos, present.copy(), present.copy(), tx


@njit(parallel=True, cache=True)
def _d2d_exchange_parallel(pos, d_hat, order, present, radius, loss, edge_loss, lossy, chan_keys,
                 t, cap, budget_keys):
    R, N = d_hat.shape
    heard_d = np.full((R, N), np.inf)
    heard_pos = pos.copy()
    tx = np.zeros(R, dtype=np.int64)
    for r in prange(R):
        if cap >= 0:
            inq = _budget_run(pos[r], d_hat[r], present[r], radius, loss, edge_loss, lossy,
                              chan_keys[r], t, cap, budget_keys[r], heard_d[r], heard_pos[r])
        else:
            inq = _tree_run(pos[r], d_hat[r], order[r], present[r], radius, loss, edge_loss,
                            lossy, chan_keys[r], t, heard_d[r], heard_pos[r])
        tx[r] = TX_PER_D2D_INQUIRY * inq
    return heard_d, heard_pos, present.copy(), present.copy(), tx


@njit(cache=True)
def _tree_run(pos, d_hat, order, present, radius, loss, edge_loss, lossy, key, t, heard_d,
              heard_pos):
    """One run's D2D search; fills heard_d/heard_pos, returns the inquiries made. Lossless:
    a pair loop (at most BRUTE_MAX_AGENTS) or the cell aggregates of `d2d_grid`; lossy: the
    tree. order: the agents in reading order (stable argsort of d_hat), read only by the
    tree; may be empty for a lossless run (then computed if the tree is needed after all)."""
    N = d_hat.size
    if not lossy and N <= BRUTE_MAX_AGENTS:
        ag = np.empty(N, dtype=np.int64)
        m = 0
        for i in range(N):
            if present[i] and np.isfinite(pos[i, 0]) and np.isfinite(pos[i, 1]):
                ag[m] = i
                m += 1
        return _brute_min_run(pos, d_hat, ag[:m], radius, heard_d, heard_pos) if m >= 2 else 0
    if not lossy:
        inquiries = grid_min_run(pos, d_hat, present, radius, heard_d, heard_pos, -1)
        if inquiries >= 0:
            return inquiries
    if order.size != N:  # positions too far apart for the grid: the tree needs the order
        order = np.argsort(d_hat, kind="mergesort")
    perm0 = np.empty(N, dtype=np.int64)
    m = 0
    for i in order:  # the present agents, ascending in reading
        if present[i] and np.isfinite(pos[i, 0]) and np.isfinite(pos[i, 1]):
            perm0[m] = i
            m += 1
    if m < 2:
        return 0
    if m <= BRUTE_MAX_AGENTS:
        return _brute_run(pos, d_hat, perm0[:m], radius, loss, edge_loss, lossy, key, t,
                          heard_d, heard_pos)
    depth = 0
    while (m >> depth) > LEAF_SIZE:
        depth += 1
    n_nodes = (1 << (depth + 1)) - 1
    perm = np.empty((depth + 1, m), dtype=np.int64)
    perm[0] = perm0[:m]
    lo, hi = np.empty(n_nodes, dtype=np.int64), np.empty(n_nodes, dtype=np.int64)
    bb = np.empty((n_nodes, 4))  # x0, x1, y0, y1 of each node's points
    lo[0], hi[0] = 0, m
    scratch = np.empty(m)
    for level in range(depth + 1):
        first = (1 << level) - 1
        for node in range(first, 2 * first + 1):
            a, b = lo[node], hi[node]
            x0 = y0 = np.inf
            x1 = y1 = -np.inf
            for k in range(a, b):
                i = perm[level, k]
                x0, x1 = min(x0, pos[i, 0]), max(x1, pos[i, 0])
                y0, y1 = min(y0, pos[i, 1]), max(y1, pos[i, 1])
            bb[node, 0], bb[node, 1], bb[node, 2], bb[node, 3] = x0, x1, y0, y1
            if level == depth:
                continue
            axis = 0 if x1 - x0 >= y1 - y0 else 1
            half = (b - a) // 2
            for k in range(a, b):
                scratch[k - a] = pos[perm[level, k], axis]
            split = kth_smallest(scratch[: b - a], half - 1) if half > 0 else -np.inf
            below = 0
            for k in range(a, b):
                below += pos[perm[level, k], axis] < split
            ties = half - below  # points at the split value that still go left
            left, right = a, a + half
            for k in range(a, b):  # stable: both children stay in reading order
                i = perm[level, k]
                c = pos[i, axis]
                if c < split or (c == split and ties > 0):
                    if c == split:
                        ties -= 1
                    perm[level + 1, left] = i
                    left += 1
                else:
                    perm[level + 1, right] = i
                    right += 1
            lo[2 * node + 1], hi[2 * node + 1] = a, a + half
            lo[2 * node + 2], hi[2 * node + 2] = a + half, b
    slot = np.empty(N, dtype=np.int64)  # where each agent sits in the leaves' order
    for k in range(m):
        slot[perm[depth, k]] = k
    r2 = radius * radius
    inquiries = 0
    cap = 0
    for leaf in range((1 << depth) - 1, n_nodes):
        cap = max(cap, hi[leaf] - lo[leaf])
    best, src = np.empty(cap), np.empty(cap, dtype=np.int64)
    stack = np.empty(2 * depth + 2, dtype=np.int64)
    stack_level = np.empty(2 * depth + 2, dtype=np.int64)
    for leaf in range((1 << depth) - 1, n_nodes):  # one walk per leaf of query agents
        qa, qb = lo[leaf], hi[leaf]
        best[:] = np.inf
        src[:] = -1
        qx0, qx1, qy0, qy1 = bb[leaf, 0], bb[leaf, 1], bb[leaf, 2], bb[leaf, 3]
        top = 0
        stack[0], stack_level[0] = 0, 0
        while top >= 0:
            node, level = stack[top], stack_level[top]
            top -= 1
            x0, x1, y0, y1 = bb[node, 0], bb[node, 1], bb[node, 2], bb[node, 3]
            nx = max(x0 - qx1, 0.0, qx0 - x1)
            ny = max(y0 - qy1, 0.0, qy0 - y1)
            if nx * nx + ny * ny > r2:
                continue  # no query agent of the leaf reaches the node
            a, b = lo[node], hi[node]
            fx, fy = max(qx1 - x0, x1 - qx0), max(qy1 - y0, y1 - qy0)
            whole = fx * fx + fy * fy <= r2
            if not whole and level < depth:
                stack[top + 1], stack_level[top + 1] = 2 * node + 2, level + 1
                stack[top + 2], stack_level[top + 2] = 2 * node + 1, level + 1
                top += 2
                continue
            for q in range(qa, qb):  # the node wholly within r of the leaf, or a leaf pair
                me = perm[depth, q]
                x, y = pos[me, 0], pos[me, 1]
                bq = q - qa
                certain = whole
                if not certain:
                    nx = max(x0 - x, 0.0, x - x1)
                    ny = max(y0 - y, 0.0, y - y1)
                    if nx * nx + ny * ny > r2:
                        continue
                    fx, fy = max(x - x0, x1 - x), max(y - y0, y1 - y)
                    certain = fx * fx + fy * fy <= r2
                if certain:  # every agent of the node is within r of this one
                    inquiries += b - a - (1 if a <= slot[me] < b else 0)
                    for k in range(a, b):
                        j = perm[level, k]
                        if j == me:
                            continue
                        if d_hat[j] >= best[bq]:
                            break
                        if lossy:
                            dx, dy = pos[j, 0] - x, pos[j, 1] - y
                            if not pair_uniform(key, t, me, j) < keep_probability(
                                    loss, edge_loss, dx * dx + dy * dy, radius, 2):
                                continue
                        best[bq], src[bq] = d_hat[j], j
                        break
                    continue
                for k in range(a, b):  # a leaf that straddles the radius: agent by agent
                    j = perm[level, k]
                    if j == me:
                        continue
                    dx, dy = pos[j, 0] - x, pos[j, 1] - y
                    d2 = dx * dx + dy * dy
                    if d2 <= r2:
                        inquiries += 1
                        if d_hat[j] < best[bq] and (not lossy or pair_uniform(key, t, me, j)
                                                    < keep_probability(loss, edge_loss, d2,
                                                                       radius, 2)):
                            best[bq], src[bq] = d_hat[j], j
        for q in range(qa, qb):
            if src[q - qa] >= 0:
                me, j = perm[depth, q], src[q - qa]
                heard_d[me] = best[q - qa]
                heard_pos[me, 0], heard_pos[me, 1] = pos[j, 0], pos[j, 1]
    return inquiries


@njit(cache=True)
def _brute_min_run(pos, d_hat, agents, radius, heard_d, heard_pos):
    """`_search_run` for small lossless swarms, no sort: every unordered pair once; each
    agent keeps the lowest reading within r (ties: the lowest index). `agents` ascending."""
    m = agents.size
    xs, ys, ds = np.empty(m), np.empty(m), np.empty(m)
    for k in range(m):
        j = agents[k]
        xs[k], ys[k], ds[k] = pos[j, 0], pos[j, 1], d_hat[j]
    r2 = radius * radius
    inquiries = 0
    best = np.full(m, -1, dtype=np.int64)
    low = np.full(m, np.inf)
    for q in range(m):  # candidates reach q in ascending index: strict < keeps the lowest
        x, y = xs[q], ys[q]
        bq, lq, dq = best[q], low[q], ds[q]
        for k in range(q + 1, m):
            dx, dy = xs[k] - x, ys[k] - y
            if dx * dx + dy * dy <= r2:
                inquiries += 2
                dk = ds[k]
                if dk < lq or bq < 0:
                    bq, lq = k, dk
                if dq < low[k] or best[k] < 0:
                    best[k], low[k] = q, dq
        best[q], low[q] = bq, lq
    for q in range(m):
        k = best[q]
        if k >= 0:
            me = agents[q]
            heard_d[me] = ds[k]
            heard_pos[me, 0], heard_pos[me, 1] = xs[k], ys[k]
    return inquiries


@njit(cache=True)
def _brute_run(pos, d_hat, agents, radius, loss, edge_loss, lossy, key, t, heard_d,
               heard_pos):
    """`_tree_run` for small swarms: every pair of the present `agents` (reading order)."""
    m = agents.size
    xs, ys = np.empty(m), np.empty(m)
    for k in range(m):
        xs[k], ys[k] = pos[agents[k], 0], pos[agents[k], 1]
    r2 = radius * radius
    inquiries = 0
    found = np.full(m, -1, dtype=np.int64)
    for q in range(m):  # each unordered pair once (d2 is symmetric bit for bit)
        x, y = xs[q], ys[q]
        mine = found[q]  # set by an earlier (better) agent already, or still -1
        for k in range(q + 1, m):  # ascending in reading: the first delivered is the best
            dx, dy = xs[k] - x, ys[k] - y
            d2 = dx * dx + dy * dy
            if d2 <= r2:
                inquiries += 2
                if found[k] < 0 and (not lossy or pair_uniform(key, t, agents[k], agents[q])
                                     < keep_probability(loss, edge_loss, d2, radius, 2)):
                    found[k] = q
                if mine < 0 and (not lossy or pair_uniform(key, t, agents[q], agents[k])
                                 < keep_probability(loss, edge_loss, d2, radius, 2)):
                    mine = k
        found[q] = mine
    for q in range(m):
        if found[q] >= 0:
            me, j = agents[q], agents[found[q]]
            heard_d[me] = d_hat[j]
            heard_pos[me, 0], heard_pos[me, 1] = pos[j, 0], pos[j, 1]
    return inquiries


@njit(cache=True)
def _budget_run(pos, d_hat, present, radius, loss, edge_loss, lossy, key, t, cap,
                budget_key, heard_d, heard_pos):
    """One run with a per-round budget: of the P inquiries within r, the `cap` with the
    smallest budget keys are served (all if P <= cap), in key order (all: receiver, then
    source order). Pairs come from a cell grid (cell >= r), so time is O(N + P) and memory
    O(N + cap): only pairs with a key below a threshold tau are kept, tau raised until at
    least cap of them are."""
    ag, start, items, nx, ny = _grid(pos, present, radius)
    n_all = _grid_pairs(pos, ag, start, items, nx, ny, radius, budget_key, t, 2.0,
                        np.empty(0, np.int64), np.empty(0, np.int64), np.empty(0))
    if n_all <= cap:
        tau, n = 2.0, n_all
    else:
        tau = min(1.0, 1.1 * cap / n_all + 8.0 / np.sqrt(n_all) + 1e-12)
        while True:
            n = _grid_pairs(pos, ag, start, items, nx, ny, radius, budget_key, t, tau,
                            np.empty(0, np.int64), np.empty(0, np.int64), np.empty(0))
            if n >= cap or tau >= 1.0:
                break
            tau = min(1.0, 2.0 * tau)
    pi, pj, keys = np.empty(n, np.int64), np.empty(n, np.int64), np.empty(n)
    _grid_pairs(pos, ag, start, items, nx, ny, radius, budget_key, t, tau, pi, pj, keys)
    if n_all > cap:
        served = np.argsort(keys, kind="mergesort")[:cap]
    else:  # everyone is served: receiver order, then source order (as a pair loop would)
        served = np.argsort(pi * d_hat.size + pj, kind="mergesort")
    for s in served:
        i, j = pi[s], pj[s]
        if lossy:
            dx, dy = pos[j, 0] - pos[i, 0], pos[j, 1] - pos[i, 1]
            if not pair_uniform(key, t, i, j) < keep_probability(loss, edge_loss,
                                                                 dx * dx + dy * dy, radius, 2):
                continue
        if d_hat[j] < heard_d[i]:
            heard_d[i] = d_hat[j]
            heard_pos[i, 0], heard_pos[i, 1] = pos[j, 0], pos[j, 1]
    return served.size


@njit(cache=True)
def _grid(pos, present, radius):
    """The present agents with finite positions in a cell grid of cells >= radius (at most
    ~4 cells per agent): agents `ag`, cell c's agents items[start[c]:start[c + 1]]."""
    ag, m, x0, x1, y0, y1 = searchable(pos, present)
    ag = ag[:m]
    if m == 0:
        x0 = x1 = y0 = y1 = 0.0
    side = max(x1 - x0, y1 - y0, radius)
    cell = max(radius, side / max(2.0 * np.sqrt(m), 1.0)) * (1.0 + 1e-9)
    nx, ny = int((x1 - x0) / cell) + 1, int((y1 - y0) / cell) + 1
    cid = np.empty(m, np.int64)
    start = np.zeros(nx * ny + 1, np.int64)
    for k in range(m):
        i = ag[k]
        c = min(int((pos[i, 0] - x0) / cell), nx - 1) * ny + min(int((pos[i, 1] - y0) / cell),
                                                                ny - 1)
        cid[k] = c
        start[c + 1] += 1
    for c in range(nx * ny):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    items = np.empty(m, np.int64)
    for k in range(m):
        items[fill[cid[k]]] = ag[k]
        fill[cid[k]] += 1
    return ag, start, items, nx, ny


@njit(cache=True)
def _grid_pairs(pos, ag, start, items, nx, ny, radius, budget_key, t, tau, pi, pj, keys):
    """Count the ordered pairs (i, j), i != j within radius whose budget key < tau; fill
    pi/pj/keys with them unless those are empty. Returns the count."""
    r2 = radius * radius
    store = pi.size > 0
    n = 0
    for cx in range(nx):
        for cy in range(ny):
            a0, a1 = start[cx * ny + cy], start[cx * ny + cy + 1]
            for ox in range(max(cx - 1, 0), min(cx + 2, nx)):
                for oy in range(max(cy - 1, 0), min(cy + 2, ny)):
                    b0, b1 = start[ox * ny + oy], start[ox * ny + oy + 1]
                    for a in range(a0, a1):
                        i = items[a]
                        x, y = pos[i, 0], pos[i, 1]
                        for b in range(b0, b1):
                            j = items[b]
                            dx, dy = pos[j, 0] - x, pos[j, 1] - y
                            if j == i or dx * dx + dy * dy > r2:
                                continue
                            u = pair_uniform(budget_key, t, i, j) if tau <= 1.0 else 0.0
                            if u < tau:
                                if store:
                                    pi[n], pj[n], keys[n] = i, j, u
                                n += 1
    return n
