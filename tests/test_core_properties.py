"""Properties of Algorithm 1: speed limit, monotone bests, spill never read by decisions."""

import ast
from pathlib import Path

import numpy as np
import pytest

import mavswarm.core.world as world
from mavswarm.core.channel import ChannelConfig
from mavswarm.core.pso import PsoParams, init_swarm
from mavswarm.core.rng import BatchRng
from mavswarm.core.schemes import SchemeConfig
from mavswarm.core.step import swarm_round

SCHEMES = [SchemeConfig("dt"), SchemeConfig("bs", k=2), SchemeConfig("d2d", radius_m=80.0),
           SchemeConfig("dt", channel=ChannelConfig(loss=0.3)),
           SchemeConfig("bs", k=1, channel=ChannelConfig(loss=0.3))]


def _fly(cfg, rounds=40, runs=4, n=30, pso=None, seed=3):
    """Yield (pos_before, out) of every round with a synthetic world."""
    pso = pso or PsoParams()
    rng = BatchRng(seed, runs)
    spill = np.array([400.0, 300.0])
    pos = world.initial_positions(n, (640, 600), rng)
    d = world.sense(pos, spill, 1.0, rng)
    state = init_swarm(pos, d)
    spent = np.zeros(runs, np.int64)
    for _ in range(rounds):
        out = swarm_round(state, pos, d, np.ones((runs, n), bool), cfg, pso, rng, spent)
        yield pos, state, out
        state, pos = out.state, out.target_m
        spent += out.tx
        d = world.sense(pos, spill, 1.0, rng)


@pytest.mark.parametrize("cfg", SCHEMES, ids=lambda c: f"{c.kind}-{c.channel.loss}")
@pytest.mark.parametrize("random", ["uniform", "uniform2", "normal"])
def test_speed_never_exceeds_vmax(cfg, random):
    for pos, _, out in _fly(cfg, pso=PsoParams(random=random, v_max_m=5.0)):
        step = np.linalg.norm(out.target_m - pos, axis=-1)
        assert step.max() <= 5.0 + 1e-9


@pytest.mark.parametrize("cfg", SCHEMES, ids=lambda c: f"{c.kind}-{c.channel.loss}")
def test_bests_never_get_worse(cfg):
    for _, before, out in _fly(cfg):
        assert (out.state.best_d_m <= before.best_d_m).all()
        assert (out.state.nbest_d_m <= before.nbest_d_m).all()


def test_decision_path_never_reads_the_spill(monkeypatch):
    """swarm_round must work with the world model made unreachable."""
    rng = BatchRng(0, 2)
    pos = rng.random("init", (20, 2)) * 600
    d = rng.random("sensor", (20,)) * 300
    state = init_swarm(pos, d)

    def forbidden(*_a, **_k):
        raise AssertionError("decision code read the true spill")

    monkeypatch.setattr(world, "true_distance_m", forbidden)
    monkeypatch.setattr(world, "sense", forbidden)
    for cfg in SCHEMES:
        swarm_round(state, pos, d, np.ones((2, 20), bool), cfg, PsoParams(), rng,
                    np.zeros(2, np.int64))


def test_decision_modules_do_not_import_world_or_metrics():
    core = Path(world.__file__).parent
    for name in ("pso", "schemes", "scheme_api", "step", "d2d", "bs", "dt", "sampling",
                 "channel", "rng"):
        tree = ast.parse((core / f"{name}.py").read_text())
        imported = {getattr(n, "module", None) for n in ast.walk(tree)
                    if isinstance(n, ast.ImportFrom)}
        imported |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        assert not imported & {"mavswarm.core.world", "mavswarm.core.metrics", "socket",
                               "asyncio"}, name


def test_targets_clamped_to_map():
    rng = BatchRng(0, 1)
    pos = np.array([[[0.5, 599.5], [639.0, 1.0]]])
    d = np.array([[10.0, 20.0]])
    state = init_swarm(pos + [[[-50, 50], [50, -50]]], d)  # bests outside the map pull outward
    out = swarm_round(state, pos, d, np.ones((1, 2), bool), SchemeConfig("dt"), PsoParams(),
                      rng, np.zeros(1, np.int64), bounds_m=(640.0, 600.0))
    assert (out.target_m >= 0).all() and (out.target_m[..., 0] <= 640).all()
    assert (out.target_m[..., 1] <= 600).all()
