"""Seeds, batch independence, neighbour search paths, and the paper's qualitative results."""

import math

import numpy as np
import pytest

from mavswarm.core.channel import ChannelConfig
from mavswarm.core.rng import BatchRng, fill_normal32, fill_uniform32, pair_uniforms
from mavswarm.core.schemes import SchemeConfig, exchange
from mavswarm.mission import AgentsSpec, Mission
from mavswarm.montecarlo import simulate

LOSSY = ChannelConfig(loss=0.2)
CASES = [SchemeConfig("dt"), SchemeConfig("bs", k=1), SchemeConfig("bs", k=12),
         SchemeConfig("d2d", radius_m=100.0, channel=LOSSY),
         SchemeConfig("dt", channel=LOSSY, budget_per_round=60),
         SchemeConfig("bs", k=None, budget_per_round=300, channel=LOSSY),
         SchemeConfig("d2d", radius_m=150.0, budget_per_round=400, channel=LOSSY)]


@pytest.mark.parametrize("scheme", CASES, ids=lambda s: f"{s.kind}-{s.k}-{s.channel.loss}")
def test_run_depends_only_on_seed_and_index(scheme):
    m = Mission(rounds=30, agents=AgentsSpec(40), scheme=scheme)
    big = simulate(m, runs=5, seed=7)
    again = simulate(m, runs=5, seed=7)
    part = simulate(m, runs=2, seed=7, run_offset=3)
    np.testing.assert_array_equal(big.final_pos_m, again.final_pos_m)
    np.testing.assert_array_equal(big.final_pos_m[3:], part.final_pos_m)
    np.testing.assert_array_equal(big.tx[:, 3:], part.tx)
    other = simulate(m, runs=5, seed=8)
    assert not np.array_equal(big.final_pos_m, other.final_pos_m)


def test_block_and_in_kernel_draws_equal_one_call_per_round():
    """Counter-based draws: a block of calls, the kernels' own fill functions (what the
    compiled loop computes) and one call per round give the same values; a run's values do
    not depend on the batch; other streams and shapes are different values."""
    a, b, c = BatchRng(3, 2), BatchRng(3, 2), BatchRng(3, [1])
    for method, fill in (("random", fill_uniform32), ("standard_normal", fill_normal32)):
        one = np.array([a._draw("pso", method, (7, 2)) for _ in range(100)])  # (100, R, 7, 2)
        block = b.block32("pso", method, (7, 2), 100)  # (R, 100, 7, 2)
        np.testing.assert_array_equal(one, block.swapaxes(0, 1))
        keys, c0 = BatchRng(3, 2).claim("pso", method, (7, 2), 100)
        out = np.empty(14, np.float32)
        for t in (0, 57, 99):
            fill(keys[1], c0 + t, out)
            np.testing.assert_array_equal(out.reshape(7, 2), one[t, 1])
        np.testing.assert_array_equal(np.array([c._draw("pso", method, (7, 2))[0]
                                                for _ in range(100)]), one[:, 1])
    other = BatchRng(3, 2)
    assert not np.array_equal(other.random32("pso", (7, 2)), other.random32("sensor", (7, 2)))
    assert not np.array_equal(BatchRng(3, 2).random32("pso", (7, 3))[:, :, :2], one[0])


def test_counter_based_draws_have_their_distributions():
    """24-bit uniforms on [0, 1) and ziggurat normals, checked against the exact CDFs with
    Kolmogorov-Smirnov on 200,000 values (fixed seed; the bound 0.005 is above the 0.1 %
    critical value 1.95/sqrt(n) = 0.0044, and a 1 % error in the normals' scale would
    exceed it)."""
    rng = BatchRng(11, 2)
    u = np.sort(rng.random32("pso", (100_000,)).ravel().astype(np.float64))
    z = np.sort(rng.normal32("sensor", (100_000,)).ravel().astype(np.float64))
    n = u.size
    hi, lo = np.arange(1, n + 1) / n, np.arange(n) / n
    assert max(np.max(hi - u), np.max(u - lo)) < 0.005
    assert u[0] >= 0.0 and u[-1] < 1.0
    cdf = 0.5 * (1.0 + np.array([math.erf(x / math.sqrt(2.0)) for x in z]))
    assert max(np.max(hi - cdf), np.max(cdf - lo)) < 0.005
    assert abs(z.mean()) < 0.01 and abs(z.std() - 1.0) < 0.01
    assert z.min() < -3.5 and z.max() > 3.5  # the tails are there (ziggurat's base strip)


def test_ten_thousand_agents_d2d_round_runs():
    m = Mission(rounds=2, runs=1, agents=AgentsSpec(10_000), scheme=SchemeConfig("d2d",
                                                                               radius_m=50.0))
    res = simulate(m)
    # mean neighbours within 50 m at density 10000/(640*600): about 200 per agent
    per_agent = res.tx[1, 0] / 2 / 10_000
    assert 120 < per_agent < 220


def _paper(scheme, runs=40, rounds=300, seed=2024):
    return simulate(Mission(rounds=rounds, agents=AgentsSpec(50), scheme=scheme), runs=runs,
                    seed=seed)


def test_bs_converges_even_at_k1():
    res = _paper(SchemeConfig("bs", k=1))
    assert (res.rounds_to_target >= 0).mean() >= 0.95  # paper: guaranteed convergence


def test_d2d_at_10m_does_not_converge():
    res = _paper(SchemeConfig("d2d", radius_m=10.0))
    assert (res.rounds_to_target >= 0).mean() <= 0.05
    assert res.within[-1].mean() < 0.2


def test_dt_needs_fewer_transmissions_than_bs():
    dt, bs = _paper(SchemeConfig("dt")), _paper(SchemeConfig("bs", k=1))
    assert (dt.tx_to_target >= 0).all() and (bs.tx_to_target >= 0).all()
    # DT spends 2I per round, BS K=1 4I: at equal rounds that is half; demand 1.6x margin
    assert np.median(bs.tx_to_target) > 1.6 * np.median(dt.tx_to_target)


def test_normal_coefficients_do_not_converge():
    from mavswarm.core.pso import PsoParams

    res = simulate(Mission(rounds=300, agents=AgentsSpec(50), pso=PsoParams(random="normal")),
                   runs=10, seed=5)
    assert (res.rounds_to_target >= 0).mean() <= 0.2


def _brute_d2d(pos, d, present, radius, channel, keys, t):
    """Every ordered pair by numpy broadcasting: inquiries, and the best delivered reading."""
    R, N = d.shape
    diff = pos[:, :, None, :] - pos[:, None, :, :]
    d2 = diff[..., 0] * diff[..., 0] + diff[..., 1] * diff[..., 1]
    nb = (d2 <= radius * radius) & present[:, :, None] & present[:, None, :]
    nb &= ~np.eye(N, dtype=bool)[None]
    inq = nb.sum(axis=(1, 2))
    if not channel.lossless:
        i, j = np.meshgrid(np.arange(N), np.arange(N), indexing="ij")
        u = pair_uniforms(keys, t, np.broadcast_to(i, (R, N, N)).copy(),
                          np.broadcast_to(j, (R, N, N)).copy())
        p = np.full(d2.shape, channel.loss)
        if channel.d2d_edge_loss is not None:
            frac = np.minimum(np.sqrt(d2) / radius, 1.0)
            p = channel.loss + (channel.d2d_edge_loss - channel.loss) * frac * frac
        nb &= u < (1.0 - p) ** 2
    vals = np.where(nb, d[:, None, :], np.inf)
    return vals.min(axis=2), np.argmin(vals, axis=2), inq


LAYOUTS = ["uniform", "clustered", "converged"]


@pytest.mark.parametrize("n", [700, 100], ids=["tree", "small"])
@pytest.mark.parametrize("layout", LAYOUTS)
@pytest.mark.parametrize("channel", [ChannelConfig(), ChannelConfig(loss=0.3),
                                     ChannelConfig(loss=0.1, d2d_edge_loss=0.8)],
                         ids=["lossless", "loss", "edge-loss"])
def test_cell_search_matches_pair_enumeration(layout, channel, n):
    """The compiled search (k-d tree; a plain pair loop for small swarms) gives every agent
    exactly the brute-force best and count."""
    rng = BatchRng(6, 3)
    if layout == "uniform":
        pos = rng.random("init", (n, 2)) * [640, 600]
    elif layout == "clustered":  # a dense blob plus a sparse field: all three cell cases
        pos = np.where(rng.random("scheme", (n, 1)) < 0.6, 300 + 25 * rng.normal("init", (n, 2)),
                       rng.random("init", (n, 2)) * [640, 600])
    else:  # everyone within 10 m: every cell certain, ~N^2 pairs counted without enumeration
        pos = 200 + 10 * rng.random("init", (n, 2))
    d = rng.random("sensor", (n,)) * 400
    present = rng.random("budget", (n,)) > 0.05
    cfg = SchemeConfig("d2d", radius_m=50.0, channel=channel)
    ex = exchange(cfg, pos, d, present, d, pos, rng, t=4)
    best, src, inq = _brute_d2d(pos, d, present, 50.0, channel, rng.pair_keys("channel"), 4)
    np.testing.assert_array_equal(ex.tx, 2 * inq)
    np.testing.assert_array_equal(ex.heard_d_m, best)
    heard = np.isfinite(best)
    assert heard.mean() > (0.5 if n > 100 else 0.2)
    np.testing.assert_array_equal(ex.heard_pos_m[heard],
                                  np.take_along_axis(pos, src[..., None], 1)[heard])
    if layout == "converged":
        assert (ex.tx == 2 * present.sum(1) * (present.sum(1) - 1)).all()


def test_d2d_budget_serves_random_subset_of_pairs():
    """cap inquiries served, the best of them delivered; the same pair keys decide."""
    rng = BatchRng(3, 2)
    pos = rng.random("init", (60, 2)) * 200
    d = rng.random("sensor", (60,))
    present = np.ones((2, 60), bool)
    cfg = SchemeConfig("d2d", radius_m=60.0, budget_per_round=2 * 150)
    ex = exchange(cfg, pos, d, present, d, pos, rng, t=2)
    assert (ex.tx == 300).all()
    full = exchange(SchemeConfig("d2d", radius_m=60.0), pos, d, present, d, pos, rng, t=2)
    assert (full.tx > 600).all()
    assert (ex.heard_d_m >= full.heard_d_m).all()  # a subset never hears better
    assert (ex.heard_d_m > full.heard_d_m).any()


def test_dense_edge_pairs_use_float64_semantics():
    """Pairs within float32 error of the radius are decided as float64 would."""
    pos = np.array([[[100.0, 100.0], [150.0, 100.0], [100.0, 150.00001], [130.0, 140.0]]])
    d = np.array([[4.0, 1.0, 2.0, 3.0]])
    h = exchange(SchemeConfig("d2d", radius_m=50.0), pos, d, np.ones((1, 4), bool), d, pos,
                 BatchRng(0, 1))
    # agent 0: agent 1 at exactly 50 m (in), agent 2 at 50.00001 m (out), agent 3 at 50 m (in)
    assert h.tx[0] == 2 * 8  # (0,1), (0,3), (1,3), (2,3), both directions
    dist = np.linalg.norm(pos[0][:, None] - pos[0][None], axis=-1)
    assert h.tx[0] == 2 * ((dist <= 50.0).sum() - 4)
    assert h.heard_d_m[0, 0] == 1.0 and (h.heard_pos_m[0, 0] == pos[0, 1]).all()
