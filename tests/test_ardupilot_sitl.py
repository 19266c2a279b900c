"""Real ArduCopter SITL: two instances fly the mission with the twin server and land.

Skipped unless an ArduCopter SITL binary is present: `$MAVSWARM_ARDUCOPTER`, or
/work/peers/ardupilot/build/sitl/bin/arducopter (how to build it: docs/twin.md, "Against
real ArduCopter SITL"). Instances 6 and 7 (TCP 5820, 5830) so a swarm on the default ports
is left alone; each in its own temporary folder (eeprom.bin, logs).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
from pathlib import Path

import pytest
import yaml

from mavswarm.mission import parse_mission
from mavswarm.twin.server import TwinOptions, run_mission

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(os.environ.get("MAVSWARM_ARDUCOPTER",
                          "/work/peers/ardupilot/build/sitl/bin/arducopter"))
PARAMS = BIN.parents[3] / "Tools" / "autotest" / "default_params" / "copter.parm"
FIRST = 6

pytestmark = pytest.mark.skipif(not (BIN.is_file() and os.access(BIN, os.X_OK)
                                     and PARAMS.is_file()),
                                reason=f"no ArduCopter SITL at {BIN}")


def _busy(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


@pytest.mark.timeout(900)  # ~41 s to ready, take-off, 20 rounds, land; loaded 2 cores
def test_two_arducopter_sitl_fly_the_mission_and_land(tmp_path):
    n = 2
    ports = [5760 + 10 * (FIRST + i) for i in range(n)]
    if any(_busy(p) for p in ports):
        pytest.skip(f"TCP {ports} in use (another SITL?)")
    procs = []
    try:
        for i in range(n):
            d = tmp_path / f"sitl{i}"
            d.mkdir()
            procs.append(subprocess.Popen(
                [str(BIN), "--model", "+", "--speedup", "1", "-I", str(FIRST + i),
                 "--sysid", str(i + 1), "--defaults", str(PARAMS)],
                cwd=d, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT))
        data = yaml.safe_load((ROOT / "missions" / "ardupilot_sitl.yaml").read_text())
        data["agents"]["count"] = n
        data["rounds"] = 20
        data["metrics"]["stop_at_fraction"] = False
        data["flight"]["connect_timeout_s"] = 60.0
        data["vehicles"]["connect"] = [f"tcp:127.0.0.1:{p}" for p in ports]
        out = tmp_path / "run"
        code = run_mission(parse_mission(data), out, progress=False,
                           options=TwinOptions(land_wait_s=150.0))
        s = json.loads((out / "summary.json").read_text())
        assert code == 0, s.get("message")
        assert s["end_states"] == {"landed": n}
        assert s["result"]["rounds"] == 20 and s["result"]["final"]["live"] == n
        for v in s["vehicles"]:
            events = [e["event"] for e in v["events"]]
            assert events[0] == "connected (ardupilot)"
            assert "param FS_GCS_ENABLE = 5 confirmed" in events and "guided" in events
            assert v["setpoint_restreams"] == 0
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
