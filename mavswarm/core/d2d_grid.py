"""Lossless D2D neighbourhoods by cell aggregates: cheap where the swarm is dense.

When a swarm clusters, every agent has thousands of neighbours within r, so a method that
visits neighbour pairs one by one does O(N^2) work a round. Here the present agents go into
a grid of cells of side about r / GRID_DIV; each cell (and each sub-cell, below) keeps its
agent count, the bounding box of its agents' actual positions and its two lowest readings
(reading, then agent index) with who holds them. Pairs of cells A, B near each other are
classified by their boxes:
- farthest points within r: all |A| |B| pairs are inquiries at once, and A's agents hear
  B's lowest reading (and B's hear A's), kept once for the whole cell;
- nearest points beyond r: no pair;
- otherwise the pair is refined: the wider cell is cut into four quadrants (created when
  first needed, so a converged swarm builds no sub-cells), or, once a cell holds at most
  LEAF agents, each of its agents is tested alone against the other cell's (sub-)cells, and
  two small cells are compared pair by pair.
A clustered swarm thus costs about O(N + cells) a round: only pairs near the radius boundary
are looked at one by one. Every pair is visited once (both directions at once).

Exact: the same neighbour set as a pair loop (box tests use the same float64 squared
distances as the point test dx*dx + dy*dy <= r*r, and rounding is monotone, so a box wholly
within or beyond r holds only pairs the point test decides alike); each agent's best heard is
the lowest reading, ties to the lowest agent index (the reference loop's "first strictly
lower"); inquiries are exact integers. Only for lossless channels: a lossy inquiry needs its
own per-pair draw (`d2d._tree_run` does that).
"""

from __future__ import annotations

import numpy as np
from numba import njit

GRID_DIV = 3  # cell side = r / GRID_DIV (unless the grid would exceed CELLS_PER_AGENT)
CELLS_PER_AGENT = 4
LEAF = 24  # a (sub-)cell of at most LEAF agents is not cut further
# node fields: float (x0, x1, y0, y1, lowest, second, best heard); int (first slot, end slot,
# who has the lowest, the second, first child or -1, who the best heard is from). A node's
# agents are slots start..end-1 of xs/ys/ds/ids.
F_X0, F_X1, F_Y0, F_Y1, F_B1, F_B2, F_NB = range(7)
I_S, I_E, I_B1, I_B2, I_CH, I_NB = range(6)


@njit(cache=True, inline="always")
def _better(d, j, bd, bj):
    """(d, j) < (bd, bj): lower reading, then lower agent index; bj < 0 is "nothing yet"
    (so a reading of inf is never heard)."""
    return d < bd or (d == bd and bj >= 0 and j < bj)


@njit(cache=True)
def _summarise(fb, ib, node, s0, s1, xs, ys, ds, ids):
    """Box and two lowest (reading, agent) of slots s0..s1-1 into node (heard: nothing)."""
    x0 = y0 = np.inf
    x1 = y1 = -np.inf
    d1 = d2 = np.inf
    j1 = j2 = -1
    for s in range(s0, s1):
        x0, x1 = min(x0, xs[s]), max(x1, xs[s])
        y0, y1 = min(y0, ys[s]), max(y1, ys[s])
        d, j = ds[s], ids[s]
        if _better(d, j, d1, j1):
            d2, j2, d1, j1 = d1, j1, d, j
        elif _better(d, j, d2, j2):
            d2, j2 = d, j
    fb[node, F_X0], fb[node, F_X1], fb[node, F_Y0], fb[node, F_Y1] = x0, x1, y0, y1
    fb[node, F_B1], fb[node, F_B2], fb[node, F_NB] = d1, d2, np.inf
    ib[node, I_S], ib[node, I_E], ib[node, I_B1], ib[node, I_B2] = s0, s1, j1, j2
    ib[node, I_CH], ib[node, I_NB] = -1, -1


@njit(cache=True)
def _split(fb, ib, n_nodes, node, xs, ys, ds, ids, ad, aj, tmp_f, tmp_i):
    """Cut node into four quadrants (about its box's centre), appended at n_nodes; the
    node arrays grow when full. Returns (fb, ib, n_nodes)."""
    if n_nodes + 4 > fb.shape[0]:
        fb2, ib2 = np.empty((2 * fb.shape[0], 7)), np.empty((2 * fb.shape[0], 6), np.int64)
        fb2[:n_nodes], ib2[:n_nodes] = fb[:n_nodes], ib[:n_nodes]
        fb, ib = fb2, ib2
    s0, s1 = ib[node, I_S], ib[node, I_E]
    x0, x1, y0, y1 = fb[node, F_X0], fb[node, F_X1], fb[node, F_Y0], fb[node, F_Y1]
    mx, my = x0 + 0.5 * (x1 - x0), y0 + 0.5 * (y1 - y0)
    if mx <= x0:  # a box one ulp wide: x0 left, x1 right
        mx = x1
    if my <= y0:
        my = y1
    cnt = np.zeros(5, np.int64)
    for s in range(s0, s1):
        cnt[1 + 2 * (xs[s] >= mx) + (ys[s] >= my)] += 1
    for q in range(4):
        cnt[q + 1] += cnt[q]
    pos = cnt[:4].copy()
    for s in range(s0, s1):  # stable: each quadrant keeps ascending agent index
        q = 2 * (xs[s] >= mx) + (ys[s] >= my)
        k = pos[q]
        pos[q] += 1
        tmp_f[k, 0], tmp_f[k, 1], tmp_f[k, 2], tmp_f[k, 3] = xs[s], ys[s], ds[s], ad[s]
        tmp_i[k, 0], tmp_i[k, 1] = ids[s], aj[s]
    for k in range(s1 - s0):
        s = s0 + k
        xs[s], ys[s], ds[s], ad[s] = tmp_f[k, 0], tmp_f[k, 1], tmp_f[k, 2], tmp_f[k, 3]
        ids[s], aj[s] = tmp_i[k, 0], tmp_i[k, 1]
    for q in range(4):
        _summarise(fb, ib, n_nodes + q, s0 + cnt[q], s0 + cnt[q + 1], xs, ys, ds, ids)
    ib[node, I_CH] = n_nodes
    return fb, ib, n_nodes + 4


@njit(cache=True, inline="always")
def _hear(fb, ib, node, d, j):
    """Every agent of node hears agent j's reading d (kept once, at the node)."""
    if _better(d, j, fb[node, F_NB], ib[node, I_NB]):
        fb[node, F_NB], ib[node, I_NB] = d, j


@njit(cache=True, inline="always")
def _hear_one(ad, aj, i, d, j):
    """Slot i hears agent j's reading d."""
    if _better(d, j, ad[i], aj[i]):
        ad[i], aj[i] = d, j


@njit(cache=True, inline="always")
def _cross(sa0, sa1, sb0, sb1, xs, ys, ds, ids, ad, aj, r2):
    """Pairs within r between two disjoint slot ranges, heard both ways; returns the
    inquiries (2 per pair)."""
    n = 0
    for s in range(sa0, sa1):
        x, y, d, j = xs[s], ys[s], ds[s], ids[s]
        bd, bj = ad[s], aj[s]
        for t in range(sb0, sb1):
            dx, dy = xs[t] - x, ys[t] - y
            if dx * dx + dy * dy <= r2:
                n += 1
                if ds[t] <= bd and _better(ds[t], ids[t], bd, bj):
                    bd, bj = ds[t], ids[t]
                if d <= ad[t] and _better(d, j, ad[t], aj[t]):
                    ad[t], aj[t] = d, j
        ad[s], aj[s] = bd, bj
    return 2 * n


@njit(cache=True, inline="always")
def _inside(s0, s1, xs, ys, ds, ids, ad, aj, r2):
    """Pairs within r inside one slot range, each once and heard both ways; returns the
    inquiries (2 per pair)."""
    n = 0
    for s in range(s0, s1):
        x, y, d, j = xs[s], ys[s], ds[s], ids[s]
        bd, bj = ad[s], aj[s]
        for t in range(s + 1, s1):
            dx, dy = xs[t] - x, ys[t] - y
            if dx * dx + dy * dy <= r2:
                n += 1
                if ds[t] <= bd and _better(ds[t], ids[t], bd, bj):
                    bd, bj = ds[t], ids[t]
                if d <= ad[t] and _better(d, j, ad[t], aj[t]):
                    ad[t], aj[t] = d, j
        ad[s], aj[s] = bd, bj
    return 2 * n


@njit(cache=True)
def searchable(pos, present):
    """The present agents with finite positions: (indices in ag[:m], m, x0, x1, y0, y1), the
    bounds of their positions (+-inf when m == 0)."""
    ag = np.empty(present.size, np.int64)
    m = 0
    x0 = y0 = np.inf
    x1 = y1 = -np.inf
    for i in range(present.size):
        if present[i] and np.isfinite(pos[i, 0]) and np.isfinite(pos[i, 1]):
            ag[m] = i
            m += 1
            x0, x1 = min(x0, pos[i, 0]), max(x1, pos[i, 0])
            y0, y1 = min(y0, pos[i, 1]), max(y1, pos[i, 1])
    return ag, m, x0, x1, y0, y1


@njit(cache=True)
def grid_min_run(pos, d_hat, present, radius, heard_d, heard_pos, spare=-1):
    """One lossless run: for every present agent with a finite position, the lowest reading
    within radius (ties: the lowest index) into heard_d/heard_pos (left as they are for an
    agent that hears no one). Returns the number of inquiries (ordered pairs within r), or
    -1 if the positions span more than float64 can difference (the caller falls back).
    spare: room for sub-cells allocated up front (-1: m // 2 + 64; the arrays grow when
    full, which a test forces with 0)."""
    ag, m, x0, x1, y0, y1 = searchable(pos, present)
    if m < 2:
        return 0
    span = max(x1 - x0, y1 - y0)
    if not np.isfinite(span):
        return -1
    # cells a little wider than r / GRID_DIV: cells GRID_DIV + 1 apart are surely beyond r
    cell = max(radius / GRID_DIV, span / np.sqrt(CELLS_PER_AGENT * m)) * (1.0 + 1e-9)
    nx, ny = int((x1 - x0) / cell) + 1, int((y1 - y0) / cell) + 1
    nc = nx * ny
    cid = np.empty(m, np.int64)
    start = np.zeros(nc + 1, np.int64)
    for k in range(m):
        i = ag[k]
        c = min(int((pos[i, 0] - x0) / cell), nx - 1) * ny + \
            min(int((pos[i, 1] - y0) / cell), ny - 1)
        cid[k] = c
        start[c + 1] += 1
    for c in range(nc):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    xs, ys, ds = np.empty(m), np.empty(m), np.empty(m)
    ids = np.empty(m, np.int64)
    for k in range(m):  # stable: each cell's agents in ascending index
        s = fill[cid[k]]
        fill[cid[k]] += 1
        i = ag[k]
        xs[s], ys[s], ds[s], ids[s] = pos[i, 0], pos[i, 1], d_hat[i], i
    cap = nc + (m // 2 + 64 if spare < 0 else spare)
    fb, ib = np.empty((cap, 7)), np.empty((cap, 6), np.int64)
    for c in range(nc):  # nodes 0 .. nc-1 are the grid's cells
        _summarise(fb, ib, c, start[c], start[c + 1], xs, ys, ds, ids)
    n_nodes = nc
    tmp_f, tmp_i = np.empty((m, 4)), np.empty((m, 2), np.int64)
    ad, aj = np.full(m, np.inf), np.full(m, -1, np.int64)  # what each slot heard alone
    r2 = radius * radius
    reach = int(radius / cell) + 1
    w = 2 * reach + 1
    offs = np.empty(w * w, np.int64)  # the forward half of the cell offsets that can reach
    n_off = 0
    for ox in range(0, reach + 1):
        for oy in range(-reach, reach + 1):
            if ox == 0 and oy <= 0:
                continue
            gx, gy = max(ox - 1, 0) * cell, max(abs(oy) - 1, 0) * cell
            if gx * gx + gy * gy <= r2:
                offs[n_off] = ox * w + oy + reach
                n_off += 1
    stack = np.empty((64, 2), np.int64)
    pstack = np.empty(64, np.int64)
    inquiries = 0
    for q in range(nc):
        if start[q] == start[q + 1]:
            continue
        qx, qy = q // ny, q % ny
        for o in range(-1, n_off):
            if o < 0:
                c = q
            else:
                cx, cy = qx + offs[o] // w, qy + offs[o] % w - reach
                if cx >= nx or cy < 0 or cy >= ny:
                    continue
                c = cx * ny + cy
                if start[c] == start[c + 1]:
                    continue
            stack[0, 0], stack[0, 1] = q, c
            top = 0
            while top >= 0:
                a, b = stack[top, 0], stack[top, 1]
                top -= 1
                na, nb = ib[a, I_E] - ib[a, I_S], ib[b, I_E] - ib[b, I_S]
                if na == 0 or nb == 0:
                    continue
                ax0, ax1, ay0, ay1 = fb[a, F_X0], fb[a, F_X1], fb[a, F_Y0], fb[a, F_Y1]
                bx0, bx1, by0, by1 = fb[b, F_X0], fb[b, F_X1], fb[b, F_Y0], fb[b, F_Y1]
                gx, gy = max(bx0 - ax1, 0.0, ax0 - bx1), max(by0 - ay1, 0.0, ay0 - by1)
                if gx * gx + gy * gy > r2:
                    continue
                fx, fy = max(ax1 - bx0, bx1 - ax0), max(ay1 - by0, by1 - ay0)
                if fx * fx + fy * fy <= r2:  # every pair within r
                    if a == b:  # each agent hears the cell's lowest but itself
                        inquiries += na * (na - 1)
                        for s in range(ib[a, I_S], ib[a, I_E]):
                            if ib[a, I_B1] != ids[s]:
                                _hear_one(ad, aj, s, fb[a, F_B1], ib[a, I_B1])
                            else:
                                _hear_one(ad, aj, s, fb[a, F_B2], ib[a, I_B2])
                    else:
                        inquiries += 2 * na * nb
                        _hear(fb, ib, a, fb[b, F_B1], ib[b, I_B1])
                        _hear(fb, ib, b, fb[a, F_B1], ib[a, I_B1])
                    continue
                ea, eb = max(ax1 - ax0, ay1 - ay0), max(bx1 - bx0, by1 - by0)
                if a == b:
                    if na > LEAF:
                        if ib[a, I_CH] < 0:
                            fb, ib, n_nodes = _split(fb, ib, n_nodes, a, xs, ys, ds, ids,
                                                     ad, aj, tmp_f, tmp_i)
                        ch = ib[a, I_CH]
                        if top + 11 >= stack.shape[0]:
                            stack = _grow(stack)
                        for u in range(4):
                            for v in range(u, 4):
                                top += 1
                                stack[top, 0], stack[top, 1] = ch + u, ch + v
                    else:  # every pair inside a small cell once
                        inquiries += _inside(ib[a, I_S], ib[a, I_E], xs, ys, ds, ids, ad, aj,
                                             r2)
                    continue
                if eb > ea:  # a: the wider of the two
                    a, b, na, nb, ea, eb = b, a, nb, na, eb, ea
                if na > LEAF:  # cut the wider cell
                    if ib[a, I_CH] < 0:
                        fb, ib, n_nodes = _split(fb, ib, n_nodes, a, xs, ys, ds, ids, ad, aj,
                                                 tmp_f, tmp_i)
                    ch = ib[a, I_CH]
                    if top + 5 >= stack.shape[0]:
                        stack = _grow(stack)
                    for u in range(4):
                        top += 1
                        stack[top, 0], stack[top, 1] = ch + u, b
                    continue
                sa0, sa1, sb0, sb1 = ib[a, I_S], ib[a, I_E], ib[b, I_S], ib[b, I_E]
                if nb <= LEAF:  # two small cells: pair by pair
                    inquiries += _cross(sa0, sa1, sb0, sb1, xs, ys, ds, ids, ad, aj, r2)
                    continue
                for s in range(sa0, sa1):  # a small wide cell: each agent against b's cells
                    x, y = xs[s], ys[s]
                    pstack[0] = b
                    ptop = 0
                    while ptop >= 0:
                        e = pstack[ptop]
                        ptop -= 1
                        ne = ib[e, I_E] - ib[e, I_S]
                        if ne == 0:
                            continue
                        ex0, ex1, ey0, ey1 = fb[e, F_X0], fb[e, F_X1], fb[e, F_Y0], fb[e, F_Y1]
                        gx, gy = max(ex0 - x, 0.0, x - ex1), max(ey0 - y, 0.0, y - ey1)
                        if gx * gx + gy * gy > r2:
                            continue
                        fx, fy = max(x - ex0, ex1 - x), max(y - ey0, ey1 - y)
                        if fx * fx + fy * fy <= r2:
                            inquiries += 2 * ne
                            _hear_one(ad, aj, s, fb[e, F_B1], ib[e, I_B1])
                            _hear(fb, ib, e, ds[s], ids[s])
                            continue
                        if ne > LEAF and max(ex1 - ex0, ey1 - ey0) > 0.0:
                            if ib[e, I_CH] < 0:
                                fb, ib, n_nodes = _split(fb, ib, n_nodes, e, xs, ys, ds, ids,
                                                         ad, aj, tmp_f, tmp_i)
                            if ptop + 5 >= pstack.size:
                                pstack = _grow1(pstack)
                            ch = ib[e, I_CH]
                            for u in range(4):
                                ptop += 1
                                pstack[ptop] = ch + u
                            continue
                        inquiries += _cross(s, s + 1, ib[e, I_S], ib[e, I_E], xs, ys, ds, ids,
                                            ad, aj, r2)
    _deliver(fb, ib, nc, pos, ad, aj, ids, heard_d, heard_pos)
    return inquiries


@njit(cache=True)
def _grow(stack):
    out = np.empty((2 * stack.shape[0], stack.shape[1]), stack.dtype)
    out[: stack.shape[0]] = stack
    return out


@njit(cache=True)
def _grow1(stack):
    out = np.empty(2 * stack.size, stack.dtype)
    out[: stack.size] = stack
    return out


@njit(cache=True)
def _deliver(fb, ib, nc, pos, ad, aj, ids, heard_d, heard_pos):
    """Each agent's best: what it heard alone or with a whole (sub-)cell of its own."""
    stack = np.empty(64, np.int64)
    acc_d, acc_j = np.empty(64), np.empty(64, np.int64)
    for c in range(nc):
        if ib[c, I_E] == ib[c, I_S]:
            continue
        stack[0], acc_d[0], acc_j[0] = c, np.inf, -1
        top = 0
        while top >= 0:
            node, bd, bj = stack[top], acc_d[top], acc_j[top]
            top -= 1
            if _better(fb[node, F_NB], ib[node, I_NB], bd, bj):
                bd, bj = fb[node, F_NB], ib[node, I_NB]
            ch = ib[node, I_CH]
            if ch >= 0:
                if top + 5 >= stack.size:
                    stack, acc_d, acc_j = _grow1(stack), _grow1(acc_d), _grow1(acc_j)
                for u in range(4):
                    top += 1
                    stack[top], acc_d[top], acc_j[top] = ch + u, bd, bj
                continue
            for s in range(ib[node, I_S], ib[node, I_E]):
                d, j = bd, bj
                if _better(ad[s], aj[s], d, j):
                    d, j = ad[s], aj[s]
                if j >= 0:
                    i = ids[s]
                    heard_d[i] = d
                    heard_pos[i, 0], heard_pos[i, 1] = pos[j, 0], pos[j, 1]
