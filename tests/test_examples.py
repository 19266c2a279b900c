"""docs/examples/: the MAVSDK-Python 4 and pymavlink scripts fly one emulated vehicle.

Each script runs as a user would run it (a subprocess), against an in-process emulator fleet
that sends to a free UDP port on 127.0.0.1 (PX4's layout), and must connect, arm, take off,
reach its offboard point and land; the emulator's own state confirms it.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest

from sim_backend.client import free_udp_port
from sim_backend.fleet import Fleet, FleetConfig

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "docs" / "examples"
STEPS = ("connected", "armed", "took off", "offboard: reached", "landed and disarmed")

pytestmark = pytest.mark.timeout(200)


@pytest.mark.parametrize("script,scheme", [("mavsdk_fly.py", "udpin://"),
                                           ("pymavlink_fly.py", "udpin:")])
def test_example_flies_one_emulated_vehicle(script: str, scheme: str) -> None:
    if script.startswith("mavsdk"):
        pytest.importorskip("mavsdk")
    port = free_udp_port()
    cfg = FleetConfig(count=1, listen_ports=[0], send_ports=[port], speed_factor=4.0)
    with Fleet(cfg) as fleet:
        home = fleet.state(0)["home_ne_m"]
        r = subprocess.run([sys.executable, str(EXAMPLES / script), "--url",
                            f"{scheme}127.0.0.1:{port}", "--north", "8", "--east", "-6",
                            "--timeout", "40"], capture_output=True, text=True, timeout=180)
        state = fleet.state(0)
        counters = fleet.counters(0)
    assert r.returncode == 0, r.stdout + r.stderr
    lines = r.stdout.splitlines()
    for step in STEPS:  # every step reported, in order
        assert any(line.startswith(step) for line in lines), (step, r.stdout)
    assert [next(i for i, ln in enumerate(lines) if ln.startswith(s)) for s in STEPS] == \
        sorted(next(i for i, ln in enumerate(lines) if ln.startswith(s)) for s in STEPS)
    assert state["armed"] is False and not state["height_m"] > 0.05  # landed, disarmed
    n, e = state["pos_ne_m"]
    assert math.dist((n, e), (home[0] + 8.0, home[1] - 6.0)) < 3.0  # landed under the point
    assert counters.get("rx_COMMAND_LONG", 0) >= 4
