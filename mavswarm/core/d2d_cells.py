"""Exact D2D neighbourhood best for large lossless swarms, without enumerating all pairs.

Cells of side s = r / sqrt(8): every point of the 3x3 cells around an agent's own cell is
within r of it ("certain" cells), so their best reading is a per-cell minimum (the second
smallest for the agent's own cell when the agent is that minimum). Cells at offsets up to 3
("uncertain") are scanned point by point in order of increasing reading, and only while a
reading could still beat the agent's best so far. The inquiry count (ordered pairs within r)
comes from a k-d tree's dual-tree pair count, which aggregates whole node pairs.
"""

from __future__ import annotations

import numpy as np

_OFF = 1 << 20
_CERTAIN = [(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1)]
_UNCERTAIN = sorted(((a, b) for a in range(-3, 4) for b in range(-3, 4)
                     if max(abs(a), abs(b)) > 1), key=lambda o: o[0] ** 2 + o[1] ** 2)


def pair_counts(pos_m: np.ndarray, present: np.ndarray, radius_m: float) -> np.ndarray:
    """Ordered pairs (i, j), i != j, both present, with |p_i - p_j| <= r: (R,) int64."""
    from scipy.spatial import cKDTree  # lazy: 1-2 s to import, used by large swarms only

    out = np.zeros(pos_m.shape[0], dtype=np.int64)
    for r in range(pos_m.shape[0]):
        pts = pos_m[r][present[r]]
        if len(pts) > 1:
            tree = cKDTree(pts)
            out[r] = int(tree.count_neighbors(tree, radius_m)) - len(pts)
    return out


def cell_best(pos_m: np.ndarray, d_hat_m: np.ndarray, present: np.ndarray,
              radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Best reading within r of each agent (+inf if none) and its source index: (R,N) each."""
    R, N = d_hat_m.shape
    side = radius_m / np.sqrt(8.0) * (1 - 1e-12)
    gid = np.flatnonzero(present.reshape(-1))
    flat_pos, flat_d = pos_m.reshape(-1, 2), d_hat_m.reshape(-1)
    cell = np.floor(flat_pos[gid] / side).astype(np.int64) + _OFF
    key = ((gid // N) << 42) | (cell[:, 0] << 21) | cell[:, 1]
    order = np.lexsort((flat_d[gid], key))
    skey, sg = key[order], gid[order]
    sd = flat_d[sg]
    starts = np.flatnonzero(np.r_[True, skey[1:] != skey[:-1]])
    ends = np.r_[starts[1:], len(skey)]
    ckey = skey[starts]
    best = np.full(len(sg), np.inf)
    src = np.full(len(sg), -1, dtype=np.int64)
    for a, b in _CERTAIN:
        idx, ok = _lookup(ckey, skey + (a << 21) + b)
        first = starts[idx]
        pick = first.copy()
        if a == 0 and b == 0:  # own cell: skip oneself (the minimum) for the second
            pick = np.where(sg[first] == sg, first + 1, first)
            ok &= pick < ends[idx]
        pick = np.where(ok, pick, 0)
        better = ok & (sd[pick] < best)
        best[better], src[better] = sd[pick[better]], sg[pick[better]]
    frac = flat_pos[sg] / side - (cell[order] - _OFF)  # position inside own cell, in [0, 1)
    _scan_uncertain(skey, sg, sd, flat_pos, starts, ends, ckey, radius_m, best, src,
                    frac * side, side)
    out_d = np.full(R * N, np.inf)
    out_src = np.zeros(R * N, dtype=np.int64)
    out_d[sg], out_src[sg] = best, np.maximum(src, 0) % N
    return out_d.reshape(R, N), out_src.reshape(R, N)


def _lookup(ckey: np.ndarray, nkey: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    idx = np.searchsorted(ckey, nkey)
    idx = np.minimum(idx, len(ckey) - 1)
    return idx, ckey[idx] == nkey


def _gap(off: int, inside: np.ndarray, side: float) -> np.ndarray:
    """Distance along one axis from a point (at `inside` within its cell) to a cell `off` away."""
    if off > 0:
        return off * side - inside
    if off < 0:
        return inside - (off + 1) * side
    return np.zeros_like(inside)


def _scan_uncertain(skey, sg, sd, flat_pos, starts, ends, ckey, radius, best, src, inside,
                    side) -> None:
    """Walk each (agent, uncertain cell) pair from the cell's best reading upward, checking
    a window of points per step that doubles each step (few numpy passes, bounded waste)."""
    r2 = radius * radius
    me = flat_pos[sg]
    for a, b in _UNCERTAIN:
        idx, ok = _lookup(ckey, skey + (a << 21) + b)
        reach = _gap(a, inside[:, 0], side) ** 2 + _gap(b, inside[:, 1], side) ** 2 <= r2
        agent = np.flatnonzero(ok & reach & (sd[starts[idx]] < best))
        ptr, end = starts[idx[agent]], ends[idx[agent]]
        width = 2
        while len(agent):
            cand = ptr[:, None] + np.arange(width)[None, :]
            valid = cand < end[:, None]
            cand = np.where(valid, cand, 0)
            valid &= sd[cand] < best[agent][:, None]
            diff = flat_pos[sg[cand]] - me[agent][:, None, :]
            hit = valid & (np.einsum("ijk,ijk->ij", diff, diff) <= r2)
            found = hit.any(axis=1)
            # readings ascend along a cell: the first hit is that cell's best for the agent
            first = cand[found, np.argmax(hit[found], axis=1)]
            h = agent[found]
            better = sd[first] < best[h]
            best[h[better]], src[h[better]] = sd[first[better]], sg[first[better]]
            go = ~found & valid[:, -1]
            agent, ptr, end = agent[go], ptr[go] + width, end[go]
            width = min(2 * width, 4096)
