"""`scheme.channel.retries`: a DT leg is tried up to k times in a round, one uniform per leg.

Checks, with fixed seeds: k = 1 is today's channel draw for draw (exact), the delivered
fraction is 1 - loss^k and the mean tries per leg (1 - loss^k) / (1 - loss) (statistical, with
margins), every try is a transmission, budgets hold, and bs/d2d refuse k > 1 by name.
"""

import numpy as np
import pytest

from mavswarm.core.channel import ChannelConfig
from mavswarm.core.rng import BatchRng
from mavswarm.core.schemes import SchemeConfig, exchange
from mavswarm.mission import Mission, MissionError, load_mission
from mavswarm.montecarlo import simulate


def _dt(channel: ChannelConfig, runs: int = 8, n: int = 500, seed: int = 3):
    """One DT exchange and the channel uniforms (R,N,2) it consumed."""
    rng, twin = BatchRng(seed, runs), BatchRng(seed, runs)
    pos = rng.random("init", (n, 2)) * 600
    twin.random("init", (n, 2))
    d = rng.random("sensor", (n,)) * 400
    twin.random("sensor", (n,))
    ex = exchange(SchemeConfig("dt", channel=channel), pos, d, np.ones((runs, n), bool), d,
                  pos, rng)
    return ex, twin.random32("channel", (n, 2)).astype(np.float64)


def test_one_try_is_the_plain_channel_exactly():
    ex, u = _dt(ChannelConfig(loss=0.3, retries=1))
    up = u[..., 0] < 1.0 - 0.3
    assert np.array_equal(ex.fresh, up)
    assert np.array_equal(ex.move, up & (u[..., 1] < 1.0 - 0.3))
    assert (ex.tx == 2 * 500).all()


@pytest.mark.parametrize("loss,k", [(0.3, 2), (0.5, 4), (0.8, 16)])
def test_tries_follow_the_one_uniform_rule(loss, k):
    ex, u = _dt(ChannelConfig(loss=loss, retries=k))
    keeps = 1.0 - loss ** np.arange(1, k + 1)
    tries = np.minimum((u[..., None] >= keeps).sum(axis=-1) + 1, k)  # nested thresholds
    assert np.array_equal(ex.fresh, u[..., 0] < keeps[-1])
    assert np.array_equal(ex.move, ex.fresh & (u[..., 1] < keeps[-1]))
    assert np.array_equal(ex.tx, tries.sum(axis=(1, 2)))


@pytest.mark.parametrize("loss,k", [(0.2, 1), (0.4, 3), (0.6, 5)])
def test_delivered_fraction_and_mean_tries(loss, k):
    ex, _ = _dt(ChannelConfig(loss=loss, retries=k), runs=20)  # 10,000 agents, 20,000 legs
    legs = 2 * ex.fresh.size
    delivered = ex.fresh.mean()
    assert abs(delivered - (1 - loss ** k)) < 0.015, delivered  # SE <= 0.005
    mean_tries = ex.tx.sum() / legs
    want = (1 - loss ** k) / (1 - loss)
    assert abs(mean_tries - want) < 0.03 * want, (mean_tries, want)  # SE < 0.6 %
    assert ex.tx.dtype == np.int64


def test_retries_raise_convergence_and_cost_under_loss():
    one = _mission(0.5, 1)
    three = _mission(0.5, 3)
    a, b = simulate(one, runs=30, seed=4), simulate(three, runs=30, seed=4)
    # P(agent moves) 0.25 with one try, 0.77 with three: the swarm gets there sooner...
    assert b.mean_m[20].mean() < 0.8 * a.mean_m[20].mean()
    # ...and pays for the retries: mean tries per leg 1.75 vs 1 (per served agent 3.5 vs 2)
    per_agent = b.tx[1] / three.agents.count
    assert 3.2 < per_agent.mean() < 3.8
    assert (a.tx[1:] == 2 * one.agents.count).all()


def test_per_round_budget_counts_every_try():
    ex_cfg = SchemeConfig("dt", budget_per_round=60, channel=ChannelConfig(0.5, retries=3))
    rng = BatchRng(2, 5)
    pos = rng.random("init", (50, 2)) * 600
    d = rng.random("sensor", (50,)) * 400
    ex = exchange(ex_cfg, pos, d, np.ones((5, 50), bool), d, pos, rng)
    assert (ex.tx <= 60).all() and (ex.tx >= 2 * 10).all()  # 10 served, 2..6 tries each


@pytest.mark.parametrize("kind", ["bs", "d2d"])
def test_multi_leg_schemes_refuse_retries(kind, tmp_path):
    with pytest.raises(ValueError, match="scheme.channel.retries"):
        SchemeConfig(kind, channel=ChannelConfig(0.1, retries=2))
    f = tmp_path / "m.yaml"
    f.write_text(f"scheme: {{kind: {kind}, channel: {{loss: 0.1, retries: 2}}}}\n")
    with pytest.raises(MissionError, match="scheme.channel.retries"):
        load_mission(f)


@pytest.mark.parametrize("bad", [0, 17, -1, 2.5, True])
def test_retries_bounds_are_named(bad, tmp_path):
    f = tmp_path / "m.yaml"
    f.write_text(f"scheme: {{kind: dt, channel: {{retries: {str(bad).lower()}}}}}\n")
    with pytest.raises(MissionError, match="scheme.channel.retries"):
        load_mission(f)


def _mission(loss: float, k: int) -> Mission:
    from mavswarm.mission import AgentsSpec

    return Mission(rounds=60, runs=30, agents=AgentsSpec(20),
                   scheme=SchemeConfig("dt", channel=ChannelConfig(loss=loss, retries=k)))
