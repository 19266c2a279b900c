"""A plain per-agent loop written straight from Algorithm 1 agrees with the compiled round,
round by round, when both consume the same random draws: to 1e-9 m (the loop uses Python's
math.hypot, the kernels sqrt(x*x + y*y); no fastmath reassociation)."""

import numpy as np
import pytest

from mavswarm.core.channel import ChannelConfig
from mavswarm.core.schemes import SchemeConfig
from mavswarm.mission import AgentsSpec, Mission, SensorSpec
from tests.reference_loop import record_run, reference

LOSSY = ChannelConfig(loss=0.3)
CASES = [SchemeConfig("dt"), SchemeConfig("d2d", radius_m=120.0), SchemeConfig("bs", k=3),
         SchemeConfig("bs", k=None),
         SchemeConfig("dt", channel=LOSSY), SchemeConfig("bs", k=2, channel=LOSSY),
         SchemeConfig("dt", channel=ChannelConfig(loss=0.5, retries=3)),
         SchemeConfig("d2d", radius_m=150.0, channel=LOSSY),
         SchemeConfig("d2d", radius_m=150.0, channel=ChannelConfig(loss=0.1,
                                                                   d2d_edge_loss=0.9))]


@pytest.mark.parametrize("scheme", CASES,
                         ids=lambda s: f"{s.kind}-{s.k}-{s.channel.loss}-{s.channel.d2d_edge_loss}"
                                         f"-{s.channel.retries}")
def test_reference_loop_agrees_round_by_round(scheme):
    mission = Mission(rounds=25, agents=AgentsSpec(12), scheme=scheme,
                      sensor=SensorSpec(sigma_m=1.0))
    positions, log = record_run(mission, seed=11)
    ref = reference(mission, log, mission.rounds, pair_key=log["pair_key"])
    np.testing.assert_allclose(positions, ref, rtol=0, atol=1e-9)
    assert np.abs(np.diff(ref, axis=0)).max() > 0.1  # the swarm really moved


def test_reference_loop_agrees_on_the_cell_aggregate_path():
    """Above 128 agents lossless D2D runs the cell-aggregate search (`core.d2d_grid`): the
    reference loop's plain pair scan still agrees round by round."""
    mission = Mission(rounds=20, agents=AgentsSpec(150),
                      scheme=SchemeConfig("d2d", radius_m=80.0), sensor=SensorSpec(sigma_m=1.0))
    positions, log = record_run(mission, seed=4)
    ref = reference(mission, log, mission.rounds)
    np.testing.assert_allclose(positions, ref, rtol=0, atol=1e-9)
    assert np.abs(np.diff(ref, axis=0)).max() > 0.1


def test_reference_pair_hash_matches_the_kernels():
    from mavswarm.core.rng import pair_uniforms
    from tests.reference_loop import pair_uniform

    keys = np.array([12345678901234567, 2**64 - 5], dtype=np.uint64)
    i = np.array([[0, 7, 99999], [3, 3, 0]])
    j = np.array([[1, 0, 5], [4, 4, 99998]])
    u = pair_uniforms(keys, 17, i, j)
    for r in range(2):
        for c in range(3):
            assert u[r, c] == pair_uniform(int(keys[r]), 17, int(i[r, c]), int(j[r, c]))
