"""The offline engine's compiled multi-round loop (`core.fused`) gives exactly the results of
one `swarm_round` call per round (the live path's round), for every built-in scheme and the
options it covers: bit-for-bit equal curves, transmissions, stop rounds, positions and kept
trajectories, with the same seed and run indices."""

import numpy as np
import pytest

from mavswarm.core.channel import ChannelConfig
from mavswarm.core.pso import PsoParams
from mavswarm.core.schemes import SchemeConfig
from mavswarm.mission import AgentsSpec, MetricsSpec, Mission, SensorSpec
from mavswarm.montecarlo import simulate

LOSSY = ChannelConfig(loss=0.3)
CASES = {
    "dt": (SchemeConfig("dt"), 20, {}),
    "dt-lossy-retries": (SchemeConfig("dt", channel=ChannelConfig(0.4, retries=3)), 20, {}),
    "bs-k3": (SchemeConfig("bs", k=3), 20, {}),
    "bs-full": (SchemeConfig("bs", k=None), 20, {}),
    "bs-lossy": (SchemeConfig("bs", k=2, channel=LOSSY), 20, {}),
    "d2d-small": (SchemeConfig("d2d", radius_m=100.0, channel=LOSSY), 30, {}),
    "d2d-grid": (SchemeConfig("d2d", radius_m=80.0), 300, {}),
    "d2d-tree-edge": (SchemeConfig("d2d", radius_m=80.0,
                                   channel=ChannelConfig(0.1, d2d_edge_loss=0.8)), 300, {}),
    "dt-total-budget": (SchemeConfig("dt", budget_total=600), 20, {}),
    "bs-stop": (SchemeConfig("bs", k=1), 20, {"stop": True}),
    "dt-uniform2-sigma0": (SchemeConfig("dt"), 20, {"random": "uniform2", "sigma": 0.0}),
    "bs-normal": (SchemeConfig("bs", k=2), 20, {"random": "normal"}),
}
FIELDS = ("mean_m", "median_m", "within", "tx", "rounds_to_target", "tx_to_target",
          "final_pos_m", "budget_stopped", "last_round", "trajectories_m")


@pytest.mark.parametrize("name", list(CASES))
def test_compiled_loop_equals_one_round_per_call(name):
    scheme, agents, opt = CASES[name]
    mission = Mission(rounds=70, agents=AgentsSpec(agents), scheme=scheme,
                      pso=PsoParams(random=opt.get("random", "uniform")),
                      sensor=SensorSpec(sigma_m=opt.get("sigma", 1.0)),
                      metrics=MetricsSpec(stop_at_fraction=opt.get("stop", False),
                                          fraction=0.6 if opt.get("stop") else 0.9))
    seen = []
    a = simulate(mission, runs=5, seed=8, run_offset=3, per_round=True, keep_trajectories=2)
    b = simulate(mission, runs=5, seed=8, run_offset=3, keep_trajectories=2,
                 on_round=seen.append)
    for field in FIELDS:
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
    assert seen == list(range(1, 71))
    assert np.abs(np.diff(a.mean_m, axis=0)).max() > 0.1  # the swarm really moved
    if name == "dt-total-budget":
        assert b.budget_stopped.all() and (b.last_round < 70).all()
    if name == "bs-stop":
        assert (b.last_round < 70).any() and (b.tx[b.last_round.max() + 1:] == 0).all()


def test_a_scheme_registered_over_a_built_in_name_is_the_one_that_runs():
    from mavswarm.core import scheme_api
    from mavswarm.core.schemes import DigitalTwin, Exchange

    class CostlyTwin(DigitalTwin):
        def exchange(self, view, rng):
            ex = super().exchange(view, rng)
            return Exchange(ex.heard_d_m, ex.heard_pos_m, ex.fresh, ex.move, 3 * ex.tx)

    saved = dict(scheme_api._REGISTRY)
    try:
        scheme_api.register_scheme("dt")(CostlyTwin)
        res = simulate(Mission(rounds=5, agents=AgentsSpec(10), scheme=SchemeConfig("dt")),
                       runs=2, seed=1)
    finally:
        scheme_api._REGISTRY.clear()
        scheme_api._REGISTRY.update(saved)
    assert (res.tx[1:] == 3 * 2 * 10).all()
