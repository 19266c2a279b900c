"""MAVProxy (headless, commands on stdin) flies an emulated vehicle as it flies PX4.

Skipped unless the MAVProxy package is importable (it is not a project dependency: its wheel
pulls in opencv and vtk). To run it: `pip install --target /tmp/mpx --no-deps MAVProxy pyserial`
and `PYTHONPATH=/tmp/mpx pytest tests/test_emulator_mavproxy.py`.
"""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sim_backend.client import free_udp_port
from sim_backend.fleet import Fleet, FleetConfig

pytestmark = pytest.mark.timeout(120)
SPEC = importlib.util.find_spec("MAVProxy")


@pytest.mark.skipif(SPEC is None, reason="MAVProxy not installed")
def test_mavproxy_arm_takeoff_offboard_land(tmp_path: Path) -> None:
    script = Path(SPEC.origin).parent / "mavproxy.py"
    port = free_udp_port()
    cfg = FleetConfig(count=1, listen_ports=[0], send_ports=[port], speed_factor=2.0)
    steps = [(6.0, "arm throttle"), (2.0, "takeoff 5"), (4.0, "position 1 2 3"),
             (0.0, "long DO_SET_MODE 1 6 0"), (3.0, "long DO_SET_MODE 1 4 6"), (7.0, "wp list"),
             (2.0, "param show MIS_TAKEOFF_ALT"), (1.0, "exit")]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [
        str(Path(SPEC.origin).parents[1]), os.environ.get("PYTHONPATH")])))
    with Fleet(cfg):
        proc = subprocess.Popen(
            [sys.executable, str(script), f"--master=udpin:127.0.0.1:{port}",
             f"--state-basedir={tmp_path}", "--nowait"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            env=env, cwd=tmp_path)
        try:
            for delay, line in steps:
                time.sleep(delay)
                proc.stdin.write(line + "\n")
                proc.stdin.flush()
            out, _ = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    for expected in ("ARMED", "NAV_TAKEOFF: ACCEPTED", "Mode TAKEOFF",
                     "offboard signal lost", "Mode LAND", "Disarmed by landing",
                     "Requesting 0 waypoints", "MIS_TAKEOFF_ALT  2.5"):
        assert expected in out, (expected, out[-3000:])
    # OFFBOARD lasts under a second (one setpoint): MAVProxy shows it in its prompt, and only
    # sometimes also prints "Mode OFFBOARD"
    assert "Mode OFFBOARD" in out or "OFFBOARD>" in out, out[-3000:]


@pytest.mark.skipif(SPEC is None, reason="MAVProxy not installed")
def test_mavproxy_flies_an_emulated_arducopter_by_mode_names(tmp_path: Path) -> None:
    """MAVProxy knows ArduCopter's modes by name (from HEARTBEAT autopilot 3): GUIDED, arm,
    take-off, BRAKE, LAND, over TCP as it connects to ArduPilot SITL."""
    script = Path(SPEC.origin).parent / "mavproxy.py"
    cfg = FleetConfig(count=1, listen_ports=[0], send_ports=[None], tcp_ports=[0],
                      autopilot="ardupilot", ready_delay_s=2.0, speed_factor=2.0)
    steps = [(5.0, "mode GUIDED"), (2.0, "arm throttle"), (2.0, "takeoff 5"),
             (6.0, "mode BRAKE"), (2.0, "mode LAND"), (12.0, "param show FS_GCS_ENABLE"),
             (1.0, "exit")]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [
        str(Path(SPEC.origin).parents[1]), os.environ.get("PYTHONPATH")])))
    with Fleet(cfg) as fleet:
        host, port = fleet.tcp_endpoint(0)
        proc = subprocess.Popen(
            [sys.executable, str(script), f"--master=tcp:{host}:{port}",
             f"--state-basedir={tmp_path}", "--nowait"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            env=env, cwd=tmp_path)
        climbed = 0.0
        try:
            for delay, line in steps:
                time.sleep(delay)
                if line == "mode BRAKE":
                    climbed = fleet.state(0)["height_m"]
                proc.stdin.write(line + "\n")
                proc.stdin.flush()
            out, _ = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        state = fleet.state(0)
    for expected in ("ARMED", "GUIDED", "BRAKE", "LAND", "DISARMED", "FS_GCS_ENABLE    0"):
        assert expected in out, (expected, out[-3000:])
    assert climbed > 4.0  # the take-off flew (6 wall s at 2x, 2.5 m/s up)
    assert not state["armed"] and state["mode"] == "LAND" and state["height_m"] < 0.1
