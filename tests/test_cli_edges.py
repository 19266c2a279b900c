"""Command-line edges: output folders (/proc, through a file, symlinks, locked by another
process, left by SIGKILL), absurd flags, SIGINT/SIGTERM on the offline commands, strict JSON.
Real subprocesses and real files; each case exits 0 or 2 (130/143 for signals) and never
leaves half-written results."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mavswarm.report import PARTIAL, STALE_AFTER_S, claim_out, finite_json, write_json

ROOT = Path(__file__).resolve().parents[1]
MISSION = str(ROOT / "missions" / "spill_search.yaml")
pytestmark = pytest.mark.timeout(180)


def mavswarm(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mavswarm", *args], capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT)


def small_mission(tmp_path: Path, extra: str = "") -> str:
    path = tmp_path / "small.yaml"
    path.write_text("name: small\nrounds: 20\nruns: 2\nagents: {count: 5}\n" + extra)
    return str(path)


def no_json_constants(text: str) -> dict:
    def refuse(name: str) -> None:
        raise ValueError(f"bare {name} in JSON")
    return json.loads(text, parse_constant=refuse)


@pytest.mark.parametrize("out", ["/proc/x/y", "FILE/sub", "FILE"])
def test_unusable_out_exits_2_before_any_work(tmp_path, out):
    (tmp_path / "FILE").write_text("not a folder")
    out = out.replace("FILE", str(tmp_path / "FILE"))
    for command in ("simulate", "run"):
        r = mavswarm(command, small_mission(tmp_path), "--out", out, "--quiet")
        assert r.returncode == 2, r.stderr
        assert "--out" in r.stderr and "Traceback" not in r.stderr
    assert (tmp_path / "FILE").read_text() == "not a folder"


def test_out_through_a_symlink_to_an_empty_folder_keeps_the_results(tmp_path):
    target = tmp_path / "real"
    target.mkdir()
    link = tmp_path / "link"
    link.symlink_to(target)
    r = mavswarm("simulate", small_mission(tmp_path), "--out", str(link), "--quiet")
    assert r.returncode == 0, r.stderr
    assert link.is_symlink() and (target / "summary.json").is_file()
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(PARTIAL)]


def test_out_through_a_dangling_symlink_is_refused_up_front(tmp_path):
    link = tmp_path / "link"
    link.symlink_to(tmp_path / "nowhere" / "deeper")
    r = mavswarm("simulate", small_mission(tmp_path), "--out", str(link), "--quiet")
    assert r.returncode == 2 and "dangling symlink" in r.stderr
    assert not (tmp_path / "nowhere").exists()


@pytest.mark.parametrize("runs,needle", [("1e12", "--runs"), ("1000000000000", "--runs"),
                                         ("-1", "--runs"), ("1000000", "available")])
def test_absurd_runs_exit_2(tmp_path, runs, needle):
    out = tmp_path / "out"
    r = mavswarm("simulate", MISSION, "--runs", runs, "--out", str(out), "--quiet")
    assert r.returncode == 2 and needle in r.stderr and "Traceback" not in r.stderr
    assert not out.exists()


def test_experiment_with_more_runs_than_memory_exits_2(tmp_path):
    r = mavswarm("experiment", "loss", "--runs", "1000000", "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "available" in r.stderr
    assert not (tmp_path / "o").exists()


def test_a_folder_owned_by_another_process_is_refused(tmp_path):
    out = tmp_path / "shared"
    with claim_out(out):  # this test process owns it, as a running `mavswarm` would
        r = mavswarm("simulate", small_mission(tmp_path), "--out", str(out), "--quiet")
        assert r.returncode == 2 and "in use by another mavswarm process" in r.stderr
        assert list(out.iterdir()) == []
    r = mavswarm("simulate", small_mission(tmp_path), "--out", str(out), "--quiet")
    assert r.returncode == 0, r.stderr  # the lock went with its owner


def _wait_for(cond, timeout: float = 60.0) -> None:
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise AssertionError("timed out waiting")
        time.sleep(0.05)


def _partials(folder: Path) -> list[Path]:
    return [p for p in folder.iterdir() if p.name.endswith(PARTIAL)]


@pytest.mark.timeout(240)
def test_two_live_runs_on_one_folder_second_exits_2(tmp_path):
    mission = tmp_path / "live.yaml"
    mission.write_text("name: two-writers\nseed: 1\nrounds: 4\nagents: {count: 2}\n"
                       "metrics: {stop_at_fraction: false}\n"
                       "flight: {takeoff_alt_m: 4.0, altitude_step_m: 1.0}\n"
                       "vehicles: {emulate: {speed_factor: 30.0, lockstep: true}}\n")
    out = tmp_path / "out"
    out.mkdir()  # the same empty folder for both, started together
    argv = [sys.executable, "-m", "mavswarm", "run", str(mission), "--out", str(out), "--quiet"]
    procs = [subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for _ in range(2)]
    try:
        errs = [p.communicate(timeout=200)[1] for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.communicate()
    codes = [p.returncode for p in procs]
    assert sorted(codes) == [0, 2], errs
    loser = errs[codes.index(2)]
    assert "in use by another mavswarm process" in loser or "not an empty folder" in loser
    rounds = [line.split(",")[0] for line in (out / "rounds.csv").read_text().splitlines()[1:]]
    assert rounds == [str(i) for i in range(len(rounds))] and len(rounds) >= 4  # one writer


@pytest.mark.parametrize("command", ["simulate", "experiment"])
@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_exits_with_its_code_no_traceback_nothing_written(tmp_path, command, sig, code):
    out = tmp_path / "out"
    args = ([MISSION, "--runs", "3000"] if command == "simulate"
            else ["d2d-vs-bs", "--runs", "300"])
    proc = subprocess.Popen([sys.executable, "-m", "mavswarm", command, *args, "--out",
                             str(out)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        _wait_for(lambda: bool(_partials(tmp_path)))  # the work has started
        time.sleep(0.5)
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == code, stderr
    assert "Traceback" not in stderr and "interrupted by" in stderr
    assert "wrote" not in stdout
    assert list(tmp_path.iterdir()) == []  # neither the folder nor its partial twin


def _sigkill_experiment(out: Path) -> None:
    """Start a long experiment into `out` and SIGKILL it once its work has begun."""
    proc = subprocess.Popen([sys.executable, "-m", "mavswarm", "experiment", "d2d-vs-bs",
                             "--runs", "300", "--out", str(out), "--quiet"], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait_for(lambda: bool(_partials(out.parent)))
    finally:
        proc.kill()
        proc.wait()


def test_sigkill_leaves_nothing_that_blocks_a_rerun(tmp_path):
    out = tmp_path / "out"
    _sigkill_experiment(out)
    left = _partials(tmp_path)
    assert left and out.is_dir() and list(out.iterdir()) == []  # what SIGKILL leaves
    # another run in the same parent sweeps a stale partial (unowned, older than the grace)
    old = time.time() - STALE_AFTER_S - 5
    os.utime(left[0], (old, old))
    r = mavswarm("simulate", small_mission(tmp_path), "--out", str(tmp_path / "other"),
                 "--quiet")
    assert r.returncode == 0, r.stderr
    assert _partials(tmp_path) == []
    # ...and the same folder is usable again at once
    _sigkill_experiment(out)
    r = mavswarm("simulate", small_mission(tmp_path), "--out", str(out), "--quiet")
    assert r.returncode == 0, r.stderr
    assert (out / "summary.json").is_file() and _partials(tmp_path) == []


def test_summary_json_is_strict_json(tmp_path):
    out = tmp_path / "out"
    r = mavswarm("simulate", small_mission(tmp_path, "metrics: {fraction: 1.0}\n"), "--out",
                 str(out), "--quiet")
    assert r.returncode == 0, r.stderr
    s = no_json_constants((out / "summary.json").read_text())
    assert s["mission"]["rounds"] == 20
    write_json(tmp_path / "x.json", {"a": float("nan"), "b": [float("inf"), 1.5]})
    assert no_json_constants((tmp_path / "x.json").read_text())["b"] == [None, 1.5]
    assert finite_json({"c": (float("-inf"),)}) == {"c": [None]}


def test_huge_arguments_are_cut_in_errors(tmp_path):
    huge = "x" * 100_000
    for argv in (["experiment", huge], ["simulate", MISSION, "--runs", "9" * 5000],
                 ["simulate", str(tmp_path / huge[:200])], ["emulate", "--host", huge]):
        r = mavswarm(*argv)
        assert r.returncode == 2 and "Traceback" not in r.stderr
        assert len(r.stderr) < 1500, argv[0]  # usage line + a cut message
