"""Sweeps on real Dask clusters: identical per-run rows on 1 worker, a LocalCluster and a
2-worker external cluster (`dask scheduler` + `dask worker`); resume after SIGINT / SIGTERM
equals an uninterrupted sweep; a worker killed mid-unit loses and duplicates nothing; a
different sweep in the same folder is refused."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mavswarm import simulate, sweep
from mavswarm.sweeps.spec import load_sweep

ROOT = Path(__file__).resolve().parents[1]
TABLES = ("runs.csv", "cells.csv", "curves.csv")

SMALL = """\
name: small
mission: {rounds: 25, metrics: {stop_at_fraction: false}}
runs: 6
seed: 4
unit_runs: 2
grid:
  scheme.kind: [dt, bs, d2d]
  agents.count: [8, 15]
cases: [{scheme.channel.loss: 0.0}, {scheme.channel.loss: 0.3}]
"""

# 64 units of a few tenths of a second each: long enough to be interrupted or lose a worker
LONGER = """\
name: longer
mission: {rounds: 80, metrics: {stop_at_fraction: false}}
runs: 8
seed: 2
unit_runs: 2
grid:
  scheme.kind: [dt, bs]
  agents.count: [30, 60]
  scheme.channel.loss: [0.0, 0.2]
  pso.v_max_m: [4.0, 6.0]
"""


def _cli(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "mavswarm", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def _finish(p: subprocess.Popen, timeout: float = 240) -> tuple[int, str, str]:
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        out, err = p.communicate()
        pytest.fail(f"mavswarm did not finish in {timeout} s: {err[-2000:]}")
    return p.returncode, out, err


def _tables(folder: Path) -> dict[str, bytes]:
    return {t: (folder / t).read_bytes() for t in TABLES}


def _rows(folder: Path) -> list[dict[str, str]]:
    with (folder / "runs.csv").open(newline="") as f:
        return list(csv.DictReader(f))


def _wait_units(folder: Path, n: int, p: subprocess.Popen, timeout: float = 180) -> int:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and p.poll() is None:
        done = len(list((folder / "units").glob("*.npz"))) if (folder / "units").exists() else 0
        if done >= n:
            return done
        time.sleep(0.02)
    pytest.fail(f"fewer than {n} units appeared (process returned {p.poll()})")


@pytest.fixture(scope="module")
def small_file(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("sweeps") / "small.yaml"
    p.write_text(SMALL)
    return p


@pytest.fixture(scope="module")
def longer(tmp_path_factory, dask_cluster) -> tuple[Path, Path]:
    """The LONGER sweep file and its uninterrupted result on the external cluster."""
    from distributed import Client

    d = tmp_path_factory.mktemp("longer")
    (d / "longer.yaml").write_text(LONGER)
    with Client(dask_cluster.address) as client:
        sweep(d / "longer.yaml", d / "ref", client=client, progress=False, plots=False)
    return d / "longer.yaml", d / "ref"


def test_same_rows_on_one_worker_local_cluster_and_external_cluster(small_file, tmp_path,
                                                                    dask_cluster):
    one = sweep(small_file, tmp_path / "one", workers=1, progress=False, plots=False)
    assert one.computed_runs == 12 * 6 and one.units == 12 * 3
    assert one.cluster == "inline"  # the cost model: shorter than starting a cluster
    local = _cli("sweep", str(small_file), "--out", str(tmp_path / "local"), "--quiet",
                 "--no-plots", "--cluster", "processes")
    ext = _cli("sweep", str(small_file), "--out", str(tmp_path / "ext"), "--quiet", "--no-plots",
               "--scheduler", dask_cluster.address, "--workers", "2")
    threads = sweep(small_file, tmp_path / "threads", progress=False, plots=False,
                    cluster="threads")
    assert threads.cluster == "threads" and threads.units == 12 * 3
    for p in (local, ext):
        rc, _, err = _finish(p)
        assert rc == 0, err
    ref = _tables(tmp_path / "one")
    for name in ("local", "ext", "threads"):
        assert _tables(tmp_path / name) == ref, name
    meta = json.loads((tmp_path / "local" / "sweep.json").read_text())
    assert meta["timing"]["cluster"] == "processes"
    # and the rows are the engine's own figures for (mission, seed, run index)
    sw = load_sweep(small_file)
    rows = _rows(tmp_path / "ext")
    assert len(rows) == 72 and len({(r["cell"], r["run"]) for r in rows}) == 72
    cell = sw.cells[5]
    res = simulate(cell.mission, runs=6, seed=cell.mission.seed)
    mine = [r for r in rows if r["cell"] == "5"]
    np.testing.assert_array_equal([float(r["final_mean_distance_m"]) for r in mine],
                                  res.mean_m[-1])
    np.testing.assert_array_equal([int(r["total_tx"]) for r in mine], res.cum_tx[-1])
    assert [int(r["run"]) for r in mine] == list(range(6))


@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)],
                         ids=["SIGINT", "SIGTERM"])
def test_interrupted_sweep_resumes_to_the_uninterrupted_tables(longer, tmp_path, dask_cluster,
                                                               sig, code):
    path, ref = longer
    out = tmp_path / "out"
    args = ("sweep", str(path), "--out", str(out), "--scheduler", dask_cluster.address,
            "--no-plots")
    p = _cli(*args)
    _wait_units(out, 3, p)
    p.send_signal(sig)
    rc, _, err = _finish(p, 60)
    assert rc == code, err
    assert "resume" in err
    kept = len(list((out / "units").glob("*.npz")))
    assert 3 <= kept < 64
    assert not (out / "runs.csv").exists()
    rc, stdout, err = _finish(_cli(*args, "--quiet"))
    assert rc == 0, err
    assert f"{kept * 2} reused" in stdout and f"{128 - kept * 2} runs computed" in stdout
    assert _tables(out) == _tables(ref)


def test_killed_worker_loses_and_duplicates_nothing(longer, tmp_path, dask_cluster):
    from distributed import Client

    path, ref = longer
    victim = dask_cluster.add_worker("victim")
    try:
        dask_cluster.wait_for_workers(3)
        out = tmp_path / "out"
        p = _cli("sweep", str(path), "--out", str(out), "--scheduler", dask_cluster.address,
                 "--quiet", "--no-plots")
        with Client(dask_cluster.address) as c:
            addr = next(a for a, w in c.scheduler_info()["workers"].items()
                        if w["name"] == "victim")
            deadline = time.monotonic() + 120
            while not c.processing().get(addr):  # the victim holds a unit in flight
                assert time.monotonic() < deadline and p.poll() is None, "victim got no work"
                time.sleep(0.01)
            os.kill(victim.pid, signal.SIGKILL)
        victim.wait(timeout=30)
        rc, _, err = _finish(p)
        assert rc == 0, err
    finally:
        if "victim" in dask_cluster.workers:
            dask_cluster.stop_worker("victim")
    rows = _rows(out)
    assert len(rows) == 128 and len({(r["cell"], r["run"]) for r in rows}) == 128
    assert _tables(out) == _tables(ref)


def test_a_different_sweep_in_the_same_folder_is_refused(longer, tmp_path):
    path, ref = longer
    other = tmp_path / "other.yaml"
    other.write_text(LONGER.replace("seed: 2", "seed: 3"))
    before = {p.name: p.stat().st_mtime_ns for p in ref.iterdir()}
    rc, _, err = _finish(_cli("sweep", str(other), "--out", str(ref), "--quiet"))
    assert rc == 2 and "different sweep" in err and str(ref) in err
    assert {p.name: p.stat().st_mtime_ns for p in ref.iterdir()} == before
    # the same sweep again: nothing left to compute, same tables
    tables = _tables(ref)
    rc, stdout, err = _finish(_cli("sweep", str(path), "--out", str(ref), "--quiet",
                                   "--no-plots"))
    assert rc == 0 and "0 runs computed, 128 reused" in stdout, err
    assert _tables(ref) == tables
