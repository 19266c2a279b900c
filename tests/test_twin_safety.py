"""Nobody is left in the air: every exit path lands what flew, over real UDP with the emulator.

Each test ends a mission a different way (an error in the round loop, a full disk, a
start-up that falls short, a vehicle lost for good, one that comes back after the mission
ended, lost vehicles at the stop criterion) and checks the per-vehicle end states, the exit
code and the message. Outcomes only, never durations: the machine is shared.
"""

from __future__ import annotations

import errno
import os
import threading
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mavswarm.mission import parse_mission
from mavswarm.twin.server import TwinOptions, run_mission
from mavswarm.twin.tlog import read_tlog
from sim_backend.fleet import Fleet, FleetConfig
from tests.conftest import free_port, mission_dict, summary


def land_commands_in_tlog(out: Path) -> set[int]:
    """Target sysids of every NAV_LAND COMMAND_LONG the server logged."""
    mav = mavlink2.MAVLink(None)
    targets = set()
    for _, frame in read_tlog(out / "mission.tlog"):
        try:
            m = mav.decode(bytearray(frame))
        except Exception:
            continue
        if m.get_type() == "COMMAND_LONG" and m.command == mavlink2.MAV_CMD_NAV_LAND:
            targets.add(m.target_system)
    return targets


def end_states(s: dict) -> list[str]:
    return [v["end_state"] for v in s["vehicles"]]


@pytest.mark.timeout(180)
def test_an_error_inside_the_round_loop_lands_everyone_then_names_what_failed(tmp_path):
    def disk_full(t: int, _fleet) -> None:
        if t == 3:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    m = parse_mission(mission_dict(4, rounds=50))
    code = run_mission(m, tmp_path, progress=False,
                       options=TwinOptions(land_wait_s=60.0, on_round=disk_full))
    s = summary(tmp_path)
    assert code == 1 and s["exit_code"] == 1
    assert "the round loop failed: No space left on device" in s["message"]
    assert "vehicle links" not in s["message"]
    assert s["result"]["stop_reason"] == "error" and s["result"]["rounds"] == 3
    assert end_states(s) == ["landed"] * 4
    assert land_commands_in_tlog(tmp_path) == {1, 2, 3, 4}


@pytest.mark.timeout(180)
def test_a_full_disk_under_the_tlog_lands_everyone_and_says_so(tmp_path):
    """mission.tlog on /dev/full: every write fails with ENOSPC, as on a full disk."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "mission.tlog").symlink_to("/dev/full")
    m = parse_mission(mission_dict(3, rounds=50))
    code = run_mission(m, out, progress=False, options=TwinOptions(land_wait_s=60.0))
    s = summary(out)
    assert code == 1 and "No space left on device" in s["message"], s["message"]
    assert s["result"]["rounds"] <= 2  # stopped at the first round's flush
    assert end_states(s) == ["landed"] * 3
    assert all("land: ACCEPTED" in v["commands"] for v in s["vehicles"])


def external_fleet(n: int, ports: list[int], **kw) -> Fleet:
    cfg = FleetConfig(count=n, listen_ports=[0] * n, send_ports=ports, lockstep=True,
                      homes_ne_m=[[50.0 + 10 * i, 60.0] for i in range(n)],
                      spill_ne_m=(300.0, 400.0), seed=4, **kw)
    return Fleet(cfg).start()


@pytest.mark.timeout(180)
def test_a_start_up_below_min_live_fraction_lands_what_it_armed(tmp_path):
    """Vehicle 3 is cut off while 0 is arming (waves of one: 3 arms last), so only 3/4 can
    fly; min_live_fraction 1.0 wants all: the mission lands 0-2 and exits 2 naming 3."""
    n = 4
    ports = [free_port() for _ in range(n)]
    data = mission_dict(n, rounds=20, vehicles={"connect": [f"udpin:127.0.0.1:{p}" for p in ports]})
    data["sensor"] = {"source": "vehicle"}
    data["flight"]["min_live_fraction"] = 1.0
    fleet = external_fleet(n, ports)
    stop = threading.Event()

    def cut_when_0_arms() -> None:
        while not stop.is_set():
            if fleet.state(0)["armed"]:
                fleet.kill(3)
                return
            time.sleep(0.02)

    watcher = threading.Thread(target=cut_when_0_arms)
    watcher.start()
    try:
        code = run_mission(parse_mission(data), tmp_path, progress=False,
                           options=TwinOptions(land_wait_s=60.0, startup_wave=1))
    finally:
        stop.set()
        watcher.join(5)
        states = [fleet.state(i) for i in range(n)]
        fleet.stop()
    s = summary(tmp_path)
    assert code == 2 and s["result"]["stop_reason"] == "start-up failed"
    assert "only 3/4 vehicle(s) ready" in s["message"]
    assert "1 lost before arming (silent" in s["message"] and s["message"].endswith("): 3")
    assert end_states(s) == ["landed", "landed", "landed", "not_flown"]
    assert all(not st["armed"] and st["landed_state"] == 1 for st in states[:3])


@pytest.mark.timeout(180)
def test_a_vehicle_that_returns_after_the_mission_ended_is_still_landed(tmp_path):
    revived = threading.Event()

    def kill(t: int, fleet) -> None:
        if t == 2:
            fleet.kill(1)

    def revive_later(fleet) -> None:  # landing has started; vehicle 1 is still lost
        def run() -> None:
            time.sleep(1.0)
            fleet.revive(1)
            revived.set()
        threading.Thread(target=run, daemon=True).start()

    m = parse_mission(mission_dict(3, rounds=8))
    code = run_mission(m, tmp_path, progress=False,
                       options=TwinOptions(land_wait_s=90.0, on_round=kill, on_land=revive_later))
    s = summary(tmp_path)
    assert revived.is_set()
    assert code == 0, s["message"]
    assert end_states(s) == ["landed"] * 3
    events = [e["event"] for e in s["vehicles"][1]["events"]]
    assert events.index("lost") < events.index("landing") < events.index("rejoined") \
        < events.index("landed")
    assert s["lost_ever"] == 1 and s["lost_at_end"] == 0


@pytest.mark.timeout(180)
def test_a_vehicle_lost_for_good_is_reported_unreachable_and_the_exit_is_non_zero(tmp_path):
    def kill(t: int, fleet) -> None:
        if t == 2:
            fleet.kill(2)

    m = parse_mission(mission_dict(3, rounds=6))
    code = run_mission(m, tmp_path, progress=False,
                       options=TwinOptions(land_wait_s=8.0, on_round=kill))
    s = summary(tmp_path)
    assert code == 3 and not s["complete"]
    assert end_states(s) == ["landed", "landed", "unreachable"]
    assert s["not_down"] == [2]
    assert "1 vehicle(s) not confirmed landed and disarmed: 2 (unreachable)" in s["message"]
    assert s["lost_ever"] == 1 and s["lost_at_end"] == 1


@pytest.mark.timeout(180)
def test_the_stop_fraction_counts_the_whole_swarm_not_the_live_vehicles(tmp_path):
    """2 of 5 lost: at most 3/5 = 60% can be within; fraction 0.6 is reachable only if every
    live vehicle gets there, never by counting 3/3 live."""
    def kill(t: int, fleet) -> None:
        if t == 1:
            fleet.kill(0)
            fleet.kill(1)

    data = mission_dict(5, rounds=40, metrics={"stop_at_fraction": True, "fraction": 0.7},
                        flight={"takeoff_alt_m": 4.0, "altitude_step_m": 1.0,
                                "round_timeout_s": 5.0, "heartbeat_timeout_s": 1.5,
                                "connect_timeout_s": 5.0, "min_live_fraction": 0.5})
    code = run_mission(parse_mission(data), tmp_path, progress=False,
                       options=TwinOptions(land_wait_s=10.0, on_round=kill))
    s = summary(tmp_path)
    assert s["result"]["stop_reason"] == "round limit" and s["result"]["rounds"] == 40
    assert s["result"]["final"]["live"] == 3 and s["result"]["final"]["within"] <= 0.6
    rows = (tmp_path / "rounds.csv").read_text().splitlines()
    assert all(float(r.split(",")[8]) <= 0.6 + 1e-9 for r in rows[4:])
    assert code == 3  # the two lost vehicles were never confirmed down
