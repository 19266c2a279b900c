"""Real ArduCopter SITL: instances fly the mission with the twin server and land; a killed
instance is reported unreachable while the others land.

Skipped unless an ArduCopter SITL binary is present: `$MAVSWARM_ARDUCOPTER`, or
/work/peers/ardupilot/build/sitl/bin/arducopter (how to build it: docs/twin.md, "Against
real ArduCopter SITL"). Instances 6, 7, 8 (TCP 5820, 5830, 5840) so a swarm on the default
ports is left alone; each in its own temporary folder (eeprom.bin, logs). This test process is
every instance's parent for its whole life (SITL exits when its parent does) and stops each
one it started. The server is started at once: the instances are still starting, so its TCP
links are refused at first and connect when the instances listen.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
import yaml

from mavswarm.mission import parse_mission
from mavswarm.twin.server import TwinOptions, run_mission

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(os.environ.get("MAVSWARM_ARDUCOPTER",
                          "/work/peers/ardupilot/build/sitl/bin/arducopter"))
# the source tree of build/sitl/bin/arducopter (.parent never fails, unlike .parents[3])
PARAMS = (BIN.parent.parent.parent.parent / "Tools" / "autotest" / "default_params"
          / "copter.parm")
FIRST = 6

pytestmark = pytest.mark.skipif(not (BIN.is_file() and os.access(BIN, os.X_OK)
                                     and PARAMS.is_file()),
                                reason=f"no ArduCopter SITL at {BIN}")


def _busy(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


@contextmanager
def _sitl(n: int, tmp_path: Path) -> Iterator[list[subprocess.Popen]]:
    """`n` ArduCopter SITL instances (-I 6.., sysid 1..n), stopped on exit whatever happens."""
    ports = [5760 + 10 * (FIRST + i) for i in range(n)]
    if any(_busy(p) for p in ports):
        pytest.skip(f"TCP {ports} in use (another SITL?)")
    procs: list[subprocess.Popen] = []
    try:
        for i in range(n):
            d = tmp_path / f"sitl{i}"
            d.mkdir()
            procs.append(subprocess.Popen(
                [str(BIN), "--model", "+", "--speedup", "1", "-I", str(FIRST + i),
                 "--sysid", str(i + 1), "--defaults", str(PARAMS)],
                cwd=d, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT))
        yield procs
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


def _mission(n: int, rounds: int) -> dict:
    data = yaml.safe_load((ROOT / "missions" / "ardupilot_sitl.yaml").read_text())
    data["agents"]["count"] = n
    data["rounds"] = rounds
    data["metrics"]["stop_at_fraction"] = False
    data["flight"]["connect_timeout_s"] = 60.0
    data["vehicles"]["connect"] = [f"tcp:127.0.0.1:{5760 + 10 * (FIRST + i)}" for i in range(n)]
    return data


def _check_ardupilot_start(v: dict) -> list[str]:
    events = [e["event"] for e in v["events"]]
    assert events[0].startswith("link connected") or events[0] == "connected (ardupilot)"
    assert "connected (ardupilot)" in events
    assert "param FS_GCS_ENABLE = 5 confirmed" in events and "guided" in events
    return events


@pytest.mark.timeout(900)  # ~41 s to ready, take-off, 20 rounds, land: ~3 min on 2 cores
def test_two_arducopter_sitl_fly_the_mission_and_land(tmp_path):
    n = 2
    with _sitl(n, tmp_path):
        out = tmp_path / "run"
        code = run_mission(parse_mission(_mission(n, 20)), out, progress=False,
                           options=TwinOptions(land_wait_s=150.0))
    s = json.loads((out / "summary.json").read_text())
    assert code == 0, s.get("message")
    assert s["end_states"] == {"landed": n}
    assert s["result"]["rounds"] == 20 and s["result"]["final"]["live"] == n
    for v in s["vehicles"]:
        events = _check_ardupilot_start(v)
        assert "guided re-entered" not in events  # no GCS failsafe: the server never stalled
        assert v["autopilot"] == "ardupilot" and v["setpoint_restreams"] == 0


@pytest.mark.timeout(900)  # start-up ~1 min, 12 rounds, land, wait for the dead one: ~4 min
def test_a_killed_arducopter_sitl_is_reported_unreachable_and_the_others_land(tmp_path):
    """SIGKILL one of three instances in round 3: the run goes on with two, the dead one's
    TCP link closes (an event) and stays refused, it is lost, the others land; exit 3, end
    states landed 2 + unreachable 1, and `within` counts the whole swarm of three."""
    n = 3
    data = _mission(n, 12)
    data["flight"]["min_live_fraction"] = 0.5
    with _sitl(n, tmp_path) as procs:
        def kill(t: int, _fleet) -> None:
            if t == 3:
                procs[2].send_signal(signal.SIGKILL)

        out = tmp_path / "run"
        code = run_mission(parse_mission(data), out, progress=False,
                           options=TwinOptions(land_wait_s=75.0, on_round=kill))
    s = json.loads((out / "summary.json").read_text())
    assert code == 3, s.get("message")
    assert [v["end_state"] for v in s["vehicles"]] == ["landed", "landed", "unreachable"]
    assert s["not_down"] == [2] and s["lost_at_end"] == 1
    assert s["result"]["rounds"] == 12
    final = s["result"]["final"]
    assert final["live"] == 2 and final["within"] <= 2 / 3 + 1e-9
    for v in s["vehicles"]:
        _check_ardupilot_start(v)
    dead = [e["event"] for e in s["vehicles"][2]["events"]]
    closed = [e for e in dead if e.startswith("link closed")]
    assert closed and dead.index(closed[0]) < dead.index("lost")
