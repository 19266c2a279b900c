"""The lossless D2D search by cell aggregates (`core.d2d_grid`) against brute force: every
agent's best heard (lowest reading, ties to the lowest index) and the exact inquiry count,
on random, clustered, converged and lattice swarms (pairs at exactly r, duplicates, equal
readings, absent agents, non-finite positions). Fixed seeds."""

import numpy as np
import pytest

from mavswarm.core.d2d_grid import LEAF, grid_min_run
from mavswarm.core.rng import BatchRng
from mavswarm.core.schemes import SchemeConfig, exchange

pytestmark = pytest.mark.filterwarnings("ignore:invalid value:RuntimeWarning")


def _brute(pos, d, present, radius):
    """Every ordered pair by numpy (in row blocks): best reading, its agent, pair count."""
    N = d.size
    ok = present & np.isfinite(pos).all(axis=1)
    best, src, pairs = np.full(N, np.inf), np.zeros(N, np.int64), 0
    for a in range(0, N, 512):  # (inf - inf: nan, never within r)
        diff = pos[a:a + 512, None, :] - pos[None, :, :]
        d2 = diff[..., 0] * diff[..., 0] + diff[..., 1] * diff[..., 1]
        nb = (d2 <= radius * radius) & ok[a:a + 512, None] & ok[None, :]
        nb[np.arange(nb.shape[0]), np.arange(a, a + nb.shape[0])] = False
        pairs += int(nb.sum())
        vals = np.where(nb, d[None, :], np.inf)
        best[a:a + 512], src[a:a + 512] = vals.min(axis=1), np.argmin(vals, axis=1)
    return best, src, pairs


def _layout(kind, n, radius, rng):
    if kind == "uniform":
        return rng.random((n, 2)) * [640, 600]
    if kind == "clustered":  # a dense core, a halo around it at ~r, a sparse field
        u = rng.random((n, 1))
        core = 300 + 3 * rng.normal(size=(n, 2))
        ang = rng.random(n) * 2 * np.pi
        halo = 300 + (radius + 4 * rng.normal(size=n))[:, None] * np.c_[np.cos(ang), np.sin(ang)]
        return np.where(u < 0.5, core, np.where(u < 0.8, halo, rng.random((n, 2)) * 640))
    if kind == "converged":
        return 200 + 5 * rng.random((n, 2))
    # a lattice of step r/4 (and r/3): many pairs at exactly r, many duplicates
    step = radius / (4 if n % 2 else 3)
    return np.round(rng.random((n, 2)) * 12) * step


def _check(pos, d, present, radius, spare=-1):
    N = d.size
    heard, heard_pos = np.full(N, np.inf), pos.copy()
    inq = grid_min_run(pos, d, present, radius, heard, heard_pos, spare)
    best, src, pairs = _brute(pos, d, present, radius)
    assert inq == pairs
    np.testing.assert_array_equal(heard, best)
    h = np.isfinite(best)
    np.testing.assert_array_equal(heard_pos[h], pos[src[h]])
    np.testing.assert_array_equal(heard_pos[~h], pos[~h])  # untouched: heard no one
    return inq


@pytest.mark.parametrize("kind", ["uniform", "clustered", "converged", "lattice"])
@pytest.mark.parametrize("radius", [3.0, 50.0, 200.0])
def test_grid_search_matches_brute_force(kind, radius):
    rng = np.random.default_rng(17)
    for trial in range(12):
        n = int(rng.integers(2, 700)) if trial < 9 else int(rng.integers(2000, 4000))
        pos = _layout(kind, n, radius, rng)
        d = rng.random(n) * 400
        if trial % 3 == 0:
            d = np.round(d / 40)  # many equal readings: ties go to the lowest index
        present = rng.random(n) > (0.1 if trial % 2 else 0.0)
        _check(pos, d, present, radius)


def test_dense_core_cut_into_sub_cells():
    """A core of 6,000 agents within ~1 m and a ring at exactly r around it: the cells are
    cut down to sub-cells and agents are tested alone against them; still exact."""
    rng = np.random.default_rng(3)
    n_core, n_ring = 6000, 600
    core = 100 + rng.random((n_core, 2))
    ang = rng.random(n_ring) * 2 * np.pi
    ring = 100.5 + (50.0 + rng.normal(size=n_ring) * 0.3)[:, None] * np.c_[np.cos(ang),
                                                                          np.sin(ang)]
    pos = np.concatenate([core, ring])
    d = np.hypot(pos[:, 0] - 100, pos[:, 1] - 100) + rng.normal(size=pos.shape[0])
    inq = _check(pos, d, np.ones(pos.shape[0], bool), 50.0)
    assert inq > n_core * (n_core - 1)  # the core hears itself whole, and the ring in part
    assert n_core > 10 * LEAF


def test_deep_sub_cells_grow_the_node_and_stack_arrays():
    """Agents at 100 + 40 * 0.5^k (each cut peels one off) seen by probes whose circles pass
    between them: sub-cells 40 levels deep, more than the node arrays (spare = 0) and the
    64-entry stacks hold at first; still exact."""
    k = np.arange(46)
    line = np.c_[100 + 40 * 0.5 ** k, 100 + 30 * 0.5 ** k]
    probes = np.c_[50 + 40 * 0.5 ** np.arange(5, 40, 5), np.full(7, 100.0)]
    pos = np.concatenate([line, line, probes])  # duplicates too
    rng = np.random.default_rng(8)
    d = rng.random(pos.shape[0])
    for spare in (0, -1):
        _check(pos, d, np.ones(pos.shape[0], bool), 50.0, spare)


def test_duplicates_exactly_at_the_radius_and_non_finite():
    pos = np.array([[0.0, 0.0], [0.0, 0.0], [50.0, 0.0], [50.0, 0.0], [0.0, 50.0],
                    [30.0, 40.0], [30.0, 40.000001], [np.nan, 0.0], [0.0, np.inf],
                    [0.0, 0.0]] * 30)
    n = pos.shape[0]
    d = np.tile([3.0, 3.0, 1.0, 1.0, 2.0, 5.0, 0.5, 0.0, 0.0, 4.0], 30)
    present = np.ones(n, bool)
    present[9::10] = False  # absent agents neither inquire nor are heard
    _check(pos, d, present, 50.0)
    heard = np.full(n, np.inf)
    grid_min_run(pos, d, present, 50.0, heard, pos.copy(), -1)
    assert heard[0] == 1.0  # (50, 0) at exactly r, lowest index among the equal readings
    assert np.isinf(heard[7]) and np.isinf(heard[8])  # non-finite positions hear no one


def test_infinite_readings_are_never_heard_and_nan_never_wins():
    pos = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]] * 50)
    d = np.tile([np.inf, np.nan, np.inf], 50)
    heard, hp = np.full(150, np.inf), pos.copy()
    assert grid_min_run(pos, d, np.ones(150, bool), 5.0, heard, hp, -1) == 150 * 149
    assert np.isinf(heard).all() and (hp == pos).all()


def test_positions_too_far_apart_fall_back_to_the_tree():
    """Positions whose differences overflow float64: the grid declines, the tree answers,
    the exchange still equals brute force."""
    rng = np.random.default_rng(5)
    pos = rng.random((300, 2)) * 100
    pos[0], pos[1] = [1.5e308, 0.0], [-1.5e308, 0.0]
    d = rng.random(300)
    heard = np.full(300, np.inf)
    assert grid_min_run(pos, d, np.ones(300, bool), 50.0, heard, pos.copy(), -1) == -1
    ex = exchange(SchemeConfig("d2d", radius_m=50.0), pos[None], d[None], np.ones((1, 300), bool),
                  d[None], pos[None], BatchRng(0, 1))
    best, src, pairs = _brute(pos, d, np.ones(300, bool), 50.0)
    assert ex.tx[0] == 2 * pairs
    np.testing.assert_array_equal(ex.heard_d_m[0], best)
