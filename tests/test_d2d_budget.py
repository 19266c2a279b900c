"""The D2D per-round budget at any swarm size: of the ordered pairs within r, exactly the cap
with the smallest budget keys are served (a uniformly random subset), each delivering with
the channel; checked against numpy enumeration of all pairs, beyond the old 400-agent limit."""

import numpy as np
import pytest

from mavswarm.core.channel import ChannelConfig
from mavswarm.core.rng import BatchRng, pair_uniforms
from mavswarm.core.schemes import SchemeConfig, exchange


def _expected(pos, d, radius, cap, bkey, ckey, t, loss):
    n = d.size
    i, j = np.nonzero((np.linalg.norm(pos[:, None] - pos[None], axis=-1) <= radius)
                      & ~np.eye(n, dtype=bool))
    keys = pair_uniforms(np.array([bkey], np.uint64), t, np.ascontiguousarray(i[None]),
                         np.ascontiguousarray(j[None]))[0]
    pick = np.argsort(keys, kind="stable")[:cap] if i.size > cap else np.arange(i.size)
    best = np.full(n, np.inf)
    if loss:
        u = pair_uniforms(np.array([ckey], np.uint64), t, np.ascontiguousarray(i[None]),
                         np.ascontiguousarray(j[None]))[0]
        pick = pick[u[pick] < (1 - loss) ** 2]
    np.minimum.at(best, i[pick], d[j[pick]])
    return best, min(cap, i.size)


@pytest.mark.parametrize("n,cap,loss", [(60, 150, 0.0), (1500, 4000, 0.2), (1500, 10**9, 0.0),
                                        (900, 0, 0.0)])
def test_budget_serves_the_smallest_keys(n, cap, loss):
    rng = BatchRng(9, 2)
    pos = rng.random("init", (n, 2)) * 400
    d = rng.random("sensor", (n,)) * 300
    cfg = SchemeConfig("d2d", radius_m=40.0, budget_per_round=2 * cap,
                       channel=ChannelConfig(loss=loss))
    ex = exchange(cfg, pos, d, np.ones((2, n), bool), d, pos, rng, t=3)
    for r in range(2):
        best, served = _expected(pos[r], d[r], 40.0, cap, rng.pair_keys("budget")[r],
                                 rng.pair_keys("channel")[r], 3, loss)
        assert ex.tx[r] == 2 * served
        np.testing.assert_array_equal(ex.heard_d_m[r], best)
    if 0 < cap < 10**9:
        assert np.isfinite(ex.heard_d_m).mean() > 0.5
