"""The command line: --version, help with defaults, plain progress off a terminal, --quiet,
closing lines naming the target fraction."""

from __future__ import annotations

import argparse
import csv
import io
import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from mavswarm.cli import build_parser
from mavswarm.progress import Progress
from mavswarm.report import target_tag

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.timeout(300)


def mavswarm(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mavswarm", *args], capture_output=True,
                          text=True, timeout=280, cwd=ROOT)


def test_version_matches_the_package_metadata() -> None:
    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    r = mavswarm("--version")
    assert r.returncode == 0 and r.stdout.strip() == f"mavswarm {version}"


def test_every_flag_has_help_with_its_default() -> None:
    parser = build_parser()
    subs = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    missing = []
    for name, sub in subs.choices.items():
        for action in sub._actions:
            if not action.option_strings or isinstance(action, argparse._HelpAction):
                continue
            text = action.help or ""
            takes_value = action.nargs != 0
            if not text or (takes_value and "default" not in text):
                missing.append(f"{name} {action.option_strings[0]}")
    assert missing == []


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_plain_progress_lines_every_5_percent_without_carriage_returns() -> None:
    out = io.StringIO()
    with Progress(300, "simulate", stream=out) as bar:
        for _ in range(300):
            bar.update(status="x")
    lines = out.getvalue().splitlines()
    assert "\r" not in out.getvalue()
    assert len(lines) == 20 and lines[-1].startswith("simulate: 300/300 rounds (100%)")
    out = io.StringIO()
    with Progress(300, "run", stream=out, every=10) as bar:
        for _ in range(25):  # a live run stopping early: lines at 10, 20 and the last round
            bar.update()
    assert [ln.split()[1] for ln in out.getvalue().splitlines()] == ["10/300", "20/300",
                                                                      "25/300"]


def test_terminal_progress_is_a_bar_and_quiet_prints_nothing() -> None:
    tty = _Tty()
    with Progress(50, "simulate", stream=tty) as bar:
        for _ in range(50):
            bar.update()
    assert "\r" in tty.getvalue()  # tqdm's live bar, as before
    quiet = io.StringIO()
    with Progress(50, "simulate", stream=quiet, enabled=False) as bar:
        bar.update(50)
        bar.write("x")
        bar.phases("start-up", ["ready"])
    assert quiet.getvalue() == ""


def test_fleet_phases_are_reported_as_they_change() -> None:
    out = io.StringIO()
    p = Progress(10, "run", stream=out, min_gap_s=0.0)
    p.phases("start-up", ["connecting", "connecting"])
    p.phases("start-up", ["connecting", "connecting"])  # unchanged: no line
    p.phases("start-up", ["arming", "climbing"])
    p.phases("start-up", ["ready", "failed"], final=True)
    p.phases("landing", ["landing", "done"])
    assert out.getvalue().splitlines() == [
        "start-up: connected 0/2, armed 0/2, took off 0/2, offboard 0/2",
        "start-up: connected 2/2, armed 1/2, took off 0/2, offboard 0/2",
        "start-up: connected 1/2, armed 1/2, took off 1/2, offboard 1/2, failed 1/2",
        "landing: landing 1/2, landed 1/2",
    ]


def test_target_tag_follows_the_fraction() -> None:
    assert [target_tag(f) for f in (0.9, 0.75, 0.925, 1.0)] == ["90pct", "75pct", "92_5pct",
                                                                 "100pct"]


def test_simulate_progress_quiet_and_columns_named_after_the_fraction(tmp_path) -> None:
    mission = tmp_path / "m.yaml"
    mission.write_text("rounds: 40\nagents: {count: 10}\nmetrics: {fraction: 0.75}\n")
    out = tmp_path / "a"
    r = mavswarm("simulate", str(mission), "--runs", "2", "--out", str(out),
                 "--keep-trajectories", "0")
    assert r.returncode == 0, r.stderr
    lines = r.stderr.splitlines()
    assert "\r" not in r.stderr and 15 <= len(lines) <= 21, r.stderr  # ~every 5% of 40 rounds
    assert lines[-1].startswith("simulate 2 runs: 40/40 rounds (100%)")
    assert "median rounds to 75% within 10 m" in r.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert "median_rounds_to_75pct" in summary and summary["target_fraction"] == 0.75
    assert not any("90" in k for k in summary)
    header = next(csv.reader((out / "runs.csv").open()))
    assert "rounds_to_75pct" in header and "tx_to_75pct" in header
    assert not (out / "trajectories.csv").exists()  # K = 0: no maps
    r = mavswarm("simulate", str(mission), "--runs", "2", "--out", str(tmp_path / "b"),
                 "--quiet", "--keep-trajectories", "0")
    assert r.returncode == 0 and r.stderr == ""
    assert r.stdout.startswith(f"wrote {tmp_path / 'b'}: median rounds to 75%")


def test_quiet_keeps_errors_and_closing_lines_of_every_command(tmp_path) -> None:
    r = mavswarm("experiment", "loss", "--runs", "1", "--out", str(tmp_path / "e"), "--quiet")
    assert r.returncode == 0 and r.stderr == ""
    assert "target 90% within 10 m" in r.stdout
    r = mavswarm("plot", str(tmp_path / "e"), "--quiet")
    assert r.returncode == 0 and r.stdout.startswith("redrew 2 files")
    r = mavswarm("simulate", str(tmp_path / "none.yaml"), "--quiet")
    assert r.returncode == 2 and "none.yaml" in r.stderr
    r = mavswarm("mission", "--reference", "--quiet", "--out", str(tmp_path / "m.md"))
    assert r.returncode == 0 and r.stdout.startswith("wrote")
