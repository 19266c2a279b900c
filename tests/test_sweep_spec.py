"""Sweep files: how grid, cases and set combine; every cell validated before anything runs
(exit 2 naming cell, dotted key and value, nothing written); chunking; the statistics."""

from __future__ import annotations

import math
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
    assert small > 10 * big >= 1  # a 2000-agent run is cut into far smaller units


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


def test_interval_constants_equal_scipy_stats_exactly():
    """stats.py avoids importing scipy.stats (about 1 s of CPU per sweep): its t quantile,
    normal quantile and median ranks must be scipy.stats' own values, bit for bit, so the
    tables do not change."""
    from mavswarm.sweeps import stats as st

    assert stats.norm.ppf(0.975) == st._Z
    for n in [*range(1, 400), 1000, 4999, 20_000, 123_457]:
        x = np.arange(n, dtype=float)
        if n >= 2:  # the previous code's formula with scipy.stats' quantile
            m = float(x.mean())
            half = float(stats.t.ppf(0.975, n - 1) * x.std(ddof=1) / math.sqrt(n))
            assert mean_ci(x) == (m, m - half, m + half), n
        ref = int(stats.binom.ppf(0.025, n, 0.5))
        while ref > 0 and stats.binom.cdf(ref - 1, n, 0.5) * 2 > 0.05:
            ref -= 1
        assert st.median_rank(n) == ref, n
    assert st.median_rank(5) == 0 and st.median_rank(6) == 1


def test_cost_model_plans_where_the_experiment_runs():
    """The compiled engine's cost model (units.py): the paper's d2d-vs-bs experiment (11 cells
    x 300 runs, ~10 s of CPU measured) runs on worker threads in several units per worker,
    a tiny sweep inline, a per-round budget (GIL-bound Python per round) on processes."""
    from mavswarm.experiments import sweep_file
    from mavswarm.sweeps.units import (
        MAX_UNIT_RUNS,
        THREAD_UNIT_SECONDS,
        UNITS_PER_WORKER,
        plan_cluster,
        run_seconds,
    )

    sw = load_sweep(sweep_file("d2d-vs-bs"))
    by = {c.label: c.mission for c in sw.cells}
    plan = plan_cluster([(c.mission, sw.runs) for c in sw.cells], workers=2)
    assert plan.mode == "threads" and plan.workers == 2
    assert 5.0 < plan.seconds < 20.0  # 10.1 s CPU measured in one thread (bench_experiment)
    units = sum(-(-sw.runs // runs_per_unit(c.mission, plan.unit_seconds)) for c in sw.cells)
    assert units >= 2 * UNITS_PER_WORKER and plan.unit_seconds <= THREAD_UNIT_SECONDS
    # what the kernels cost, in the order measured: BS picks, D2D pairs, DT cheapest
    cost = {k: run_seconds(m) for k, m in by.items()}
    dt, bs1, bs10 = (cost[f"scheme.kind={k}"] for k in ("dt", "bs scheme.k=1", "bs scheme.k=10"))
    d2d10, d2d200 = (cost[f"scheme.kind=d2d scheme.radius_m={r}"] for r in (10, 200))
    assert dt < bs1 < bs10 < 5 * dt and dt < d2d10 <= d2d200 < 5 * dt  # measured 3.3x, 3.4x
    assert cost["scheme.kind=bs scheme.k=49"] < bs10  # all others: no picks, one best
    # a few runs: inline (below a thread cluster's start-up); forced modes are kept
    assert plan_cluster([(by["scheme.kind=dt"], 2)]).mode == "inline"
    assert plan_cluster([(by["scheme.kind=dt"], 2)], mode="processes").mode == "processes"
    with pytest.raises(ValueError, match="cluster mode"):
        plan_cluster([], mode="fibers")
    # a per-round budget runs round by round in Python: processes, and far costlier units
    budget = parse_sweep({"mission": {"rounds": 300, "agents": {"count": 50}, "scheme": {
        "kind": "dt", "budget_per_round": 60}}, "runs": 300}).cells[0].mission
    p = plan_cluster([(budget, 300)], workers=2)
    assert p.mode == "processes" and p.seconds > 2 * 300 * dt
    assert runs_per_unit(by["scheme.kind=dt"]) == MAX_UNIT_RUNS > runs_per_unit(budget)
