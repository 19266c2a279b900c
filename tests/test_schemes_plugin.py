"""A scheme from the user's own module (examples/knn_scheme.py), named from the mission:
validated parameters, exact costs, runs offline and live, named errors for bad kinds."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mavswarm.core.channel import ChannelConfig
from mavswarm.core.scheme_api import Exchange, RoundView, Scheme, register_scheme
from mavswarm.core.schemes import SchemeConfig
from mavswarm.mission import MissionError, parse_mission
from mavswarm.montecarlo import simulate

ROOT = Path(__file__).resolve().parents[1]
KNN = "examples.knn_scheme:KNearest"


def knn_mission(k: int = 4, n: int = 30, rounds: int = 120, **scheme) -> object:
    return parse_mission({"rounds": rounds, "agents": {"count": n},
                          "scheme": {"kind": KNN, "params": {"k": k}, **scheme}})


def test_knn_costs_exactly_2ki_and_converges():
    m = knn_mission(k=4)
    res = simulate(m, runs=12, seed=3)
    assert (res.tx[1:] == 2 * 4 * 30).all()  # every agent inquires its 4 nearest, every round
    assert (res.rounds_to_target >= 0).mean() >= 0.9  # 4 nearest suffice on this map
    assert res.within[-1].mean() > 0.85


def test_knn_with_everyone_equals_d2d_over_the_whole_map():
    """k = I-1 neighbours are everyone, as a radius covering the map: the same trajectories."""
    base = {"rounds": 40, "agents": {"count": 20}}
    knn = parse_mission({**base, "scheme": {"kind": KNN, "params": {"k": 19}}})
    d2d = parse_mission({**base, "scheme": {"kind": "d2d", "radius_m": 5000.0}})
    a, b = simulate(knn, runs=4, seed=9), simulate(d2d, runs=4, seed=9)
    np.testing.assert_array_equal(a.final_pos_m, b.final_pos_m)
    np.testing.assert_array_equal(a.tx, b.tx)


def test_knn_lossy_run_depends_only_on_seed_and_index():
    m = knn_mission(k=3, rounds=30, channel={"loss": 0.4})
    big, part = simulate(m, runs=5, seed=2), simulate(m, runs=2, seed=2, run_offset=3)
    np.testing.assert_array_equal(big.final_pos_m[3:], part.final_pos_m)
    lossless = simulate(knn_mission(k=3, rounds=30), runs=5, seed=2)
    assert not np.array_equal(big.final_pos_m, lossless.final_pos_m)
    assert (big.tx == lossless.tx).all()  # lost inquiries are still spent


@pytest.mark.parametrize("params, key", [({"k": 0}, "scheme.params.k"),
                                         ({"k": "many"}, "scheme.params.k"),
                                         ({"kk": 3}, "scheme.params.kk")])
def test_plugin_params_are_validated_with_named_errors(params, key):
    with pytest.raises(MissionError, match=key.replace(".", r"\.")):
        parse_mission({"scheme": {"kind": KNN, "params": params}})


def test_plugin_may_refuse_settings_at_load():
    with pytest.raises(MissionError, match="budget_per_round"):
        parse_mission({"scheme": {"kind": KNN, "budget_per_round": 100}})


@pytest.mark.parametrize("kind, msg", [("nosuchpkg.schemes:Ring", "cannot import"),
                                       ("os.path:join", "not a mavswarm Scheme"),
                                       ("ring; rm -rf", "scheme.kind must be one of"),
                                       ("mesh", "scheme.kind must be one of")])
def test_bad_kinds_name_the_field(kind, msg):
    with pytest.raises(MissionError, match=msg):
        parse_mission({"scheme": {"kind": kind}})


def test_builtin_schemes_take_no_params():
    with pytest.raises(MissionError, match="takes no params"):
        parse_mission({"scheme": {"kind": "dt", "params": {"k": 1}}})


class Deaf(Scheme):
    """Nobody hears anybody; every agent reports; costs 1 per agent (a registry test)."""

    def exchange(self, view: RoundView, rng) -> Exchange:
        R, N = view.d_hat_m.shape
        return Exchange(np.full((R, N), np.inf), view.pos_m, view.present, view.present,
                        np.full(R, N))


def test_registered_name_and_shape_check():
    register_scheme("deaf-test")(Deaf)
    m = parse_mission({"rounds": 5, "agents": {"count": 7}, "scheme": {"kind": "deaf-test"}})
    res = simulate(m, runs=2, seed=0)
    assert (res.tx[1:] == 7).all()

    class Broken(Deaf):
        def exchange(self, view, rng):
            ex = super().exchange(view, rng)
            return Exchange(ex.heard_d_m[:, :-1], ex.heard_pos_m, ex.fresh, ex.move, ex.tx)

    register_scheme("broken-test")(Broken)
    with pytest.raises(ValueError, match="broken-test: Exchange.heard_d_m has shape"):
        simulate(parse_mission({"rounds": 2, "scheme": {"kind": "broken-test"}}), runs=1)


def test_simulate_cli_with_a_plugin_scheme(tmp_path):
    path = tmp_path / "knn.yaml"
    path.write_text(f"rounds: 60\nagents: {{count: 20}}\nscheme: {{kind: '{KNN}', "
                    "params: {k: 3}}\n")
    r = subprocess.run([sys.executable, "-m", "mavswarm", "simulate", str(path), "--runs", "3",
                        "--out", str(tmp_path / "out"), "--quiet"], capture_output=True,
                       text=True, timeout=240, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "out" / "runs.csv").read_text().count("\n") == 4


@pytest.mark.timeout(120)
def test_knn_flies_live(tmp_path):
    """The live twin server runs the plug-in through the same round, runs = 1."""
    from mavswarm.twin.server import TwinOptions, run_mission
    from tests.test_twin_live import rounds_csv, small_mission

    n = 6
    m = small_mission(n=n, rounds=5, scheme={"kind": KNN, "params": {"k": 2}},
                      metrics={"stop_at_fraction": False})
    assert run_mission(m, tmp_path, progress=False, options=TwinOptions(land_wait_s=20.0)) == 0
    rows = rounds_csv(tmp_path)
    assert len(rows) == 6
    for before, row in zip(rows, rows[1:], strict=False):  # round t sees round t-1's reports
        p = int(before["reports"])
        assert int(row["model_tx"]) == 2 * min(2, max(p - 1, 0)) * p
    assert any(int(r["model_tx"]) == 2 * 2 * n for r in rows[1:])


def test_scheme_config_built_in_code_too():
    cfg = SchemeConfig(KNN, params={"k": 2}, channel=ChannelConfig(loss=0.1))
    assert cfg.params.k == 2
    assert SchemeConfig(KNN, params=cfg.params).params is cfg.params
