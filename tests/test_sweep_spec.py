"""Sweep files: how grid, cases and set combine; every cell validated before anything runs
(exit 2 naming cell, dotted key and value, nothing written); chunking; the statistics."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from mavswarm.cli import main
from mavswarm.sweeps.spec import load_sweep, parse_sweep
from mavswarm.sweeps.stats import mean_ci, median_ci, wilson_ci
from mavswarm.sweeps.units import plan_units, runs_per_unit

ROOT = Path(__file__).resolve().parents[1]


def test_grid_is_a_product_crossed_with_cases_and_a_case_overrides_the_grid():
    sw = parse_sweep({"grid": {"scheme.kind": ["dt", "bs"], "agents.count": [5, 9]},
                      "cases": [{}, {"scheme.kind": "d2d", "scheme.radius_m": 70}],
                      "set": {"rounds": 12}, "runs": 3, "seed": 5})
    got = [(c.mission.scheme.kind, c.mission.agents.count, c.mission.scheme.radius_m)
           for c in sw.cells]
    # grid points in order (last key fastest), each crossed with the cases; the d2d case
    # overrides scheme.kind, so (dt, n) x d2d and (bs, n) x d2d merge into one cell per n
    assert got == [("dt", 5, 50.0), ("d2d", 5, 70.0), ("dt", 9, 50.0), ("d2d", 9, 70.0),
                   ("bs", 5, 50.0), ("bs", 9, 50.0)]
    assert [c.index for c in sw.cells] == list(range(6))
    assert all(c.mission.rounds == 12 and c.mission.seed == 5 for c in sw.cells)
    assert sw.keys == ("scheme.kind", "agents.count", "scheme.radius_m")
    assert sw.values(sw.cells[4]) == {"scheme.kind": "bs", "agents.count": 5,
                                      "scheme.radius_m": 50.0}


def test_shipped_sweep_files_parse_with_the_paper_counts():
    sizes = {"d2d-vs-bs": 11, "bs-vs-dt": 24, "loss": 18, "example": 27, "bench36": 36}
    for name, n in sizes.items():
        sw = load_sweep(ROOT / "missions" / "sweeps" / f"{name}.yaml")
        assert len(sw.cells) == n, name
    sw = load_sweep(ROOT / "missions" / "sweeps" / "example.yaml")
    assert sw.runs == 100 and all(c.mission.seed == 1 for c in sw.cells)
    assert sw.target_label == "90pct"


def test_fingerprint_ignores_runs_but_not_seed_or_cells():
    base = {"grid": {"agents.count": [5, 9]}, "runs": 3}
    a = parse_sweep(base).fingerprint()
    assert parse_sweep({**base, "runs": 50}).fingerprint() == a
    assert parse_sweep({**base, "seed": 1}).fingerprint() != a
    assert parse_sweep({**base, "grid": {"agents.count": [5, 10]}}).fingerprint() != a


BAD = {
    "unknown mission key": ("grid: {agents.colour: [red]}", ["cell 0", "agents.colour", "red"]),
    "bad value in one cell": ("grid: {agents.count: [5, 0, 9]}",
                              ["cell 1", "agents.count", "0"]),
    "cross-field in a case": ("grid: {agents.count: [3, 8]}\ncases: [{scheme.kind: bs, "
                              "scheme.k: 4}]", ["cell 0", "scheme.k", "4"]),
    "unknown scheme": ("cases: [{scheme.kind: dt}, {scheme.kind: mesh}]",
                       ["cell 1", "scheme.kind", "mesh"]),
    "nan loss": ("grid: {scheme.channel.loss: [0.1, .nan]}",
                 ["cell 1", "scheme.channel.loss", "nan"]),
    "key through a value": ("mission: {agents: {count: 4}}\ngrid: {agents.count.x: [1]}",
                            ["cell 0", "agents.count.x=1", "section"]),
    "runs per cell": ("grid: {runs: [1, 2]}", ["runs", "top level"]),
    "empty grid axis": ("grid: {agents.count: []}", ["grid.agents.count", "non-empty"]),
    "unknown sweep key": ("gird: {agents.count: [1]}", ["gird", "unknown sweep key"]),
    "negative runs": ("runs: -4", ["runs", "-4"]),
    "huge runs": ("runs: 1000000000000", ["runs", "1000000000000"]),
    "bad base path": ("mission: nope.yaml", ["mission", "nope.yaml"]),
    "not yaml": ("grid: [unclosed", ["not valid YAML"]),
    "huge grid": ("grid: {agents.count: " + str(list(range(1, 400))) + ", pso.c1: "
                  + str([1.0 + i / 1000 for i in range(300)]) + "}", ["cells", "100000"]),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_sweep_exits_2_naming_cell_key_and_value_and_writes_nothing(case, tmp_path, capsys):
    text, words = BAD[case]
    path = tmp_path / "bad.yaml"
    path.write_text(text + "\n")
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    for w in words:
        assert w in err, (w, err)
    assert not out.exists()


def test_bad_flags_exit_2(tmp_path):
    path = ROOT / "missions" / "sweeps" / "example.yaml"
    for flags in (["--scheduler", "8786"], ["--runs", "0"], ["--workers", "x"]):
        with pytest.raises(SystemExit) as e:
            main(["sweep", str(path), "--out", str(tmp_path / "o"), *flags])
        assert e.value.code == 2
    assert not (tmp_path / "o").exists()


def test_unreachable_scheduler_exits_2_naming_the_address(tmp_path, capsys):
    import socket

    with socket.socket() as s:  # a free loopback port that nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    path = tmp_path / "s.yaml"
    path.write_text("mission: {rounds: 3}\nruns: 1\n")
    addr = f"tcp://127.0.0.1:{port}"
    assert main(["sweep", str(path), "--out", str(tmp_path / "o"), "--scheduler", addr,
                 "--quiet"]) == 2
    assert addr in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_units_cover_exactly_the_missing_runs_on_a_fixed_grid():
    done = {0, 1, 2, 5, 9}
    units = plan_units(3, 4, 10, done)
    assert [(u.start, u.count) for u in units] == [(3, 1), (4, 1), (6, 2), (8, 1)]
    covered = [r for u in units for r in range(u.start, u.start + u.count)]
    assert sorted(covered + sorted(done)) == list(range(10))
    assert [(u.start, u.count) for u in plan_units(0, 4, 10, set())] == [(0, 4), (4, 4), (8, 2)]
    assert plan_units(0, 4, 10, set(range(12))) == []
    assert [(u.start, u.count) for u in plan_units(0, 100, 10 ** 6, set())][-1] == (999900, 100)
    sw = parse_sweep({"grid": {"agents.count": [20, 2000]}, "set": {"rounds": 300}})
    small, big = (runs_per_unit(c.mission) for c in sw.cells)
    assert small > 20 * big >= 1  # a 2000-agent run is cut into far smaller units


def test_intervals_match_reference_formulas():
    rng = np.random.default_rng(0)
    x = rng.exponential(3.0, 200)
    m, lo, hi = mean_ci(x)
    ref = stats.t.interval(0.95, len(x) - 1, loc=x.mean(), scale=stats.sem(x))
    assert np.allclose((lo, hi), ref) and lo < m < hi
    # Wilson against its textbook value: 8 successes in 10 -> [0.4902, 0.9433]
    p, lo, hi = wilson_ci(8, 10)
    assert p == 0.8 and abs(lo - 0.4902) < 1e-4 and abs(hi - 0.9433) < 1e-4
    assert wilson_ci(0, 20)[1] == 0.0 and wilson_ci(20, 20)[2] == 1.0
    # the order-statistic interval of the median covers the true median ~95% (>= 95% exact)
    hits = 0
    for _ in range(2000):
        s = rng.exponential(1.0, 40)
        _, lo, hi = median_ci(s)
        hits += lo <= np.log(2) <= hi
    assert 0.93 < hits / 2000 < 0.99
    # "never" (inf) sorts last: half never -> median inf
    assert median_ci(np.array([1.0, 2.0, np.inf, np.inf]))[0] == np.inf
