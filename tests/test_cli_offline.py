"""The offline commands end to end: files written, bad input exits 2 with nothing written."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def mavswarm(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mavswarm", *args], capture_output=True,
                          text=True, timeout=240, cwd=cwd or ROOT)


def test_simulate_writes_run_folder(tmp_path):
    out = tmp_path / "sim"
    r = mavswarm("simulate", "missions/spill_search.yaml", "--runs", "6", "--seed", "3",
                 "--out", str(out), "--quiet")
    assert r.returncode == 0, r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seed"] == 3 and summary["runs"] == list(range(6))
    rows = list(csv.DictReader((out / "runs.csv").open()))
    assert len(rows) == 6 and all(int(x["rounds_to_90pct"]) > 0 for x in rows)
    assert (out / "convergence.png").read_bytes()[:4] == b"\x89PNG"


FIGURES = {"d2d-vs-bs": ["d2d_vs_bs"], "loss": ["loss"],
           "bs-vs-dt": ["comparison_bs_dt_total", "comparison_bs_dt_per_round"]}


@pytest.mark.parametrize("name", ["d2d-vs-bs", "bs-vs-dt", "loss"])
def test_experiment_quick_look(tmp_path, name, dask_cluster):
    out = tmp_path / name
    r = mavswarm("experiment", name, "--runs", "2", "--out", str(out), "--quiet",
                 "--scheduler", dask_cluster.address)
    assert r.returncode == 0, r.stderr
    cells = list(csv.DictReader((out / "cells.csv").open()))
    assert len(cells) >= 11 and all(c["n"] == "2" for c in cells)
    assert len(list(csv.DictReader((out / "runs.csv").open()))) == 2 * len(cells)
    meta = json.loads((out / "sweep.json").read_text())
    assert meta["runs"] == 2 and meta["seed"] == 0 and meta["status"] == "complete"
    for stem in FIGURES[name]:
        assert (out / f"{stem}.png").read_bytes()[:4] == b"\x89PNG"
        assert (out / f"{stem}.pdf").read_bytes()[:4] == b"%PDF"
    assert (out / "curves.csv").stat().st_size > 1000


BAD = {
    "unknown key": ("agents: {count: 5, colour: red}\n", "agents.colour"),
    "negative r": ("scheme: {kind: d2d, radius_m: -3}\n", "scheme.radius_m"),
    "K >= I": ("agents: {count: 5}\nscheme: {kind: bs, k: 5}\n", "scheme.k"),
    "sigma < 0": ("sensor: {sigma_m: -1}\n", "sensor.sigma_m"),
    "spill off map": ("spill: {x_m: 900}\n", "spill.x_m"),
    "unknown scheme": ("scheme: {kind: mesh}\n", "scheme.kind"),
    "wrong type": ("rounds: many\n", "rounds"),
    "not yaml": ("scheme: [unclosed\n", "not valid YAML"),
    "not a mapping": ("- 1\n- 2\n", "expected a mapping"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_mission_fails_clearly_and_writes_nothing(tmp_path, case):
    text, key = BAD[case]
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    out = tmp_path / "out"
    r = mavswarm("simulate", str(path), "--out", str(out), "--quiet")
    assert r.returncode == 2
    assert key in r.stderr
    assert not out.exists()


def test_missing_file_and_bad_flag(tmp_path):
    r = mavswarm("simulate", str(tmp_path / "nope.yaml"))
    assert r.returncode == 2 and "nope.yaml" in r.stderr
    r = mavswarm("simulate", "missions/spill_search.yaml", "--runs", "zero")
    assert r.returncode == 2 and "--runs" in r.stderr


def test_existing_output_folder_is_not_overwritten(tmp_path):
    out = tmp_path / "taken"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    r = mavswarm("simulate", "missions/spill_search.yaml", "--out", str(out), "--quiet")
    assert r.returncode == 2 and "not an empty folder" in r.stderr
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]


def test_bad_connect_url_fails_at_load(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("agents: {count: 1}\nvehicles: {connect: ['bogus://x']}\n")
    out = tmp_path / "out"
    r = mavswarm("run", str(path), "--out", str(out), "--quiet")
    assert r.returncode == 2 and "vehicles.connect.url" in r.stderr
    assert not out.exists()
