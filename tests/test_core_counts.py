"""Exact radio-transmission accounting of the schemes and budgets."""

import numpy as np
import pytest

from mavswarm.core.channel import ChannelConfig
from mavswarm.core.pso import PsoParams, init_swarm
from mavswarm.core.rng import BatchRng
from mavswarm.core.schemes import SchemeConfig, exchange
from mavswarm.core.step import swarm_round


def _round(cfg: SchemeConfig, n: int, runs: int = 3, seed: int = 5, spent=None):
    rng = BatchRng(seed, runs)
    pos = rng.random("init", (n, 2)) * [640, 600]
    d = rng.random("sensor", (n,)) * 500
    state = init_swarm(pos, d)
    present = np.ones((runs, n), bool)
    spent = np.zeros(runs, np.int64) if spent is None else spent
    return swarm_round(state, pos, d, present, cfg, PsoParams(), rng, spent)


@pytest.mark.parametrize("n", [2, 5, 50, 120])
def test_full_exchange_costs_match_the_paper(n):
    assert (_round(SchemeConfig("d2d", radius_m=1e4), n).tx == 2 * n * (n - 1)).all()
    assert (_round(SchemeConfig("bs", k=None), n).tx == 4 * n * (n - 1)).all()
    assert (_round(SchemeConfig("dt"), n).tx == 2 * n).all()


@pytest.mark.parametrize("k", [1, 3, 9, 20])
def test_bs_costs_4ki_per_round(k):
    assert (_round(SchemeConfig("bs", k=k), 50).tx == 4 * k * 50).all()


def test_d2d_counts_ordered_pairs_within_radius():
    rng = BatchRng(1, 2)
    pos = rng.random("init", (60, 2)) * 300
    d = rng.random("sensor", (60,))
    out = exchange(SchemeConfig("d2d", radius_m=40.0), pos, d, np.ones((2, 60), bool), d, pos, rng)
    dist = np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1)
    pairs = ((dist <= 40.0).sum(axis=(1, 2)) - 60)
    assert (out.tx == 2 * pairs).all()


def test_lost_transmissions_are_still_spent():
    lossy = ChannelConfig(loss=0.5)
    assert (_round(SchemeConfig("dt", channel=lossy), 40).tx == 80).all()
    assert (_round(SchemeConfig("bs", k=2, channel=lossy), 40).tx == 4 * 2 * 40).all()


def test_per_round_budget_bs_reduces_k_then_draws_inquirers():
    # cap 1000, I=50: floor(1000 / 200) = 5 inquiries each
    assert (_round(SchemeConfig("bs", k=None, budget_per_round=1000), 50).tx == 1000).all()
    # I=100: not one each fits (400 > 300) -> floor(300/4) = 75 random agents ask once
    assert (_round(SchemeConfig("bs", k=3, budget_per_round=300), 100).tx == 300).all()


def test_per_round_budget_dt_serves_at_most_half_the_cap():
    out = _round(SchemeConfig("dt", budget_per_round=30), 50)
    assert (out.tx == 30).all()
    assert (out.move.sum(axis=1) == 15).all()  # the 35 unserved agents hold


def test_total_budget_stops_when_next_round_would_exceed_it():
    cfg = SchemeConfig("dt", budget_total=250)
    out = _round(cfg, 50, spent=np.array([0, 100, 200]))
    assert out.executed.tolist() == [True, True, False]
    assert out.tx.tolist() == [100, 100, 0]
    assert not out.move[2].any()


def test_per_round_budget_d2d_serves_random_inquiries():
    full = _round(SchemeConfig("d2d", radius_m=1e4), 30)  # 870 inquiries, 1740 transmissions
    assert (full.tx == 1740).all()
    capped = _round(SchemeConfig("d2d", radius_m=1e4, budget_per_round=301), 30)
    assert (capped.tx == 300).all()  # floor(301 / 2) inquiries served
    under = _round(SchemeConfig("d2d", radius_m=1e4, budget_per_round=5000), 30)
    assert (under.tx == 1740).all()


def test_bs_picks_are_distinct_others_and_uniform():
    from mavswarm.core.schemes import bs_picks

    rng = BatchRng(4, 2)
    counts = np.zeros(10)
    for _ in range(400):
        picks = bs_picks(rng, 2, 10, 4)  # (2, 10, 4)
        s = np.sort(picks, axis=-1)
        assert (np.diff(s, axis=-1) > 0).all()  # distinct
        assert not (picks == np.arange(10)[None, :, None]).any()  # never itself
        counts += np.bincount(picks[:, 0].ravel(), minlength=10)
    # agent 0 asks 4 of 9 others; each other is picked with p = 4/9: 800 trials each
    expected = 800 * 4 / 9
    assert counts[0] == 0
    assert np.all(np.abs(counts[1:] - expected) < 5 * np.sqrt(expected))


@pytest.mark.parametrize("absent", [False, True])
def test_full_exchange_best_matches_brute_force(absent):
    """BS with K = every other agent: each agent hears the best of the other present ones."""
    rng = BatchRng(8, 4)
    d = rng.random("sensor", (13,))
    pos = rng.random("init", (13, 2)) * 100
    present = np.ones((4, 13), bool)
    if absent:
        present[:, [2, 7]] = False
    out = exchange(SchemeConfig("bs", k=None), pos, d, present, d, pos, rng)
    for r in range(4):
        for i in np.flatnonzero(present[r]):
            others = [j for j in np.flatnonzero(present[r]) if j != i]
            j = min(others, key=lambda j: d[r, j])
            assert out.heard_d_m[r, i] == d[r, j]
            np.testing.assert_array_equal(out.heard_pos_m[r, i], pos[r, j])
        assert out.tx[r] == 4 * len(others) * (len(others) + 1)
