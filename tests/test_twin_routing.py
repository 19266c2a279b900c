"""Who talks to whom: one UDP port for many vehicles, the two-way GCS bridge, spoofing.

Real pymavlink over real UDP on loopback against the emulator; free ports only.
"""

from __future__ import annotations

import os
import signal
import socket
import threading
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from mavswarm.mission import parse_mission
from mavswarm.twin.link import Link
from mavswarm.twin.server import TwinOptions, run_mission
from sim_backend import px4
from sim_backend.fleet import Fleet, FleetConfig
from tests.conftest import free_port, mission_dict, summary
from tests.test_twin_faults import KEY_HEX


@pytest.mark.timeout(180)
def test_one_udp_port_serves_several_vehicles_each_answered_at_its_own_address(tmp_path):
    """3 vehicles send from their own ports to one server port (PX4 instances >= 9 share
    14549 so): the server demultiplexes by sysid and answers each where it sends from."""
    n = 3
    port = free_port()
    cfg = FleetConfig(count=n, listen_ports=[0] * n, send_ports=[port] * n, lockstep=True,
                      homes_ne_m=[[50.0 + 10 * i, 60.0] for i in range(n)], sysids=[10, 11, 12],
                      spill_ne_m=(300.0, 400.0), seed=4)
    url = f"udpin:127.0.0.1:{port}"
    data = mission_dict(n, rounds=5, vehicles={"connect": [
        {"url": url, "sysid": 10}, {"url": url, "sysid": 11}, {"url": url, "sysid": 12}]})
    data["sensor"] = {"source": "vehicle"}
    with Fleet(cfg) as fleet:
        code = run_mission(parse_mission(data), tmp_path, progress=False,
                           options=TwinOptions(land_wait_s=60.0))
        states = [fleet.state(i) for i in range(n)]
    s = summary(tmp_path)
    assert code == 0, s["message"]
    assert s["result"]["rounds"] == 5 and [v["sysid"] for v in s["vehicles"]] == [10, 11, 12]
    assert [v["end_state"] for v in s["vehicles"]] == ["landed"] * 3
    assert all(st["sim_time_s"] > 0 and not st["armed"] for st in states)
    rows = (tmp_path / "rounds.csv").read_text().splitlines()[1:]
    assert all(int(r.split(",")[4]) == n for r in rows[1:])  # every vehicle reported each round
    assert s["traffic"]["by_type"]["drops"].get("foreign_sysid", 0) == 0


def _gcs_session(port: int, results: dict, done: threading.Event) -> None:
    """A pymavlink GCS (255/0) on the forward port: downloads vehicle 3's parameters, then
    switches it to HOLD through the bridge; records what it saw."""
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                     source_component=0)
    try:
        deadline = time.monotonic() + 60
        seen: set[int] = set()
        while time.monotonic() < deadline and not seen:
            m = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if m is not None:
                seen.add(m.get_srcSystem())
        got: dict[int, float] = {}
        count = None
        ask = 0.0
        while time.monotonic() < deadline and (count is None or len(got) < count):
            if time.monotonic() - ask > 2.0:  # (re)ask for the whole list
                gcs.mav.param_request_list_send(3, 1)
                ask = time.monotonic()
            m = gcs.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
            if m is not None and m.get_srcSystem() == 3:
                got[m.param_index] = m.param_value
                count = m.param_count
        results["params"] = got
        results["param_count"] = count
        ack = None
        ask = 0.0
        while time.monotonic() < deadline and ack is None:
            if time.monotonic() - ask > 1.0:
                gcs.mav.command_long_send(3, 1, mavlink2.MAV_CMD_DO_SET_MODE, 0, 1, 4, 3, 0, 0,
                                          0, 0)
                ask = time.monotonic()
            m = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2)
            if m is not None and m.get_srcSystem() == 3 and m.command == 176:
                ack = m
        results["ack"] = None if ack is None else (ack.result, ack.target_system,
                                                   ack.target_component)
        while time.monotonic() < deadline:
            m = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2)
            if (m is not None and m.get_srcSystem() == 3
                    and px4.split_custom_mode(m.custom_mode) == px4.HOLD):
                results["hold_seen"] = True
                break
    finally:
        gcs.close()
        done.set()


@pytest.mark.timeout(240)
def test_gcs_on_the_forward_port_downloads_vehicle_3_params_and_sets_its_mode(tmp_path):
    port = free_port()
    results: dict = {}
    done = threading.Event()
    gcs = threading.Thread(target=_gcs_session, args=(port, results, done))

    def faults(t: int, _fleet) -> None:
        if t == 1:
            gcs.start()
        if done.is_set() and t > 2:
            os.kill(os.getpid(), signal.SIGINT)  # end the mission (it lands)
            done.clear()

    m = parse_mission(mission_dict(4, rounds=400, gcs_forward=f"udpout:127.0.0.1:{port}"))
    try:
        code = run_mission(m, tmp_path, progress=False,
                           options=TwinOptions(land_wait_s=60.0, on_round=faults))
    finally:
        if gcs.is_alive():
            gcs.join(70)
    s = summary(tmp_path)
    assert code == 130, s["message"]
    assert results["param_count"] and len(results["params"]) == results["param_count"] > 10
    assert results["ack"] == (mavlink2.MAV_RESULT_ACCEPTED, 255, 0)  # answered to the GCS
    assert results.get("hold_seen")
    v3 = s["vehicles"][2]
    events = [e["event"] for e in v3["events"]]
    assert "gcs: DO_SET_MODE: out of the swarm" in events  # reported, not fought over
    assert "offboard re-entered" not in events
    assert [v["end_state"] for v in s["vehicles"]] == ["landed"] * 4
    assert s["traffic"]["gcs_to_vehicle_frames"] > 0
    rx = s["traffic"]["by_type"]["rx"]
    for name in ("GPS_RAW_INT", "ATTITUDE", "BATTERY_STATUS"):  # what a GCS shows, forwarded
        assert rx.get(name, {}).get("msgs", 0) > 0, name


@pytest.mark.timeout(180)
def test_embedded_vehicles_talk_only_to_their_server(tmp_path, monkeypatch):
    """3,000 HEARTBEATs at vehicle 1's port from a stranger: dropped by the vehicle, which
    keeps answering the server (nobody is lost)."""
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    fake = Link(src_system=255, src_component=190)
    hb = fake.pack(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
    counters: dict = {}

    def spoof(t: int, fleet) -> None:
        if t == 2:
            dest = fleet.endpoint(1)
            for k in range(3000):
                stranger.sendto(hb, dest)
                if k % 50 == 49:
                    time.sleep(0.001)
        if t == 6:
            counters.update(fleet.counters(1))

    monkeypatch.setenv("MAVSWARM_TEST_SIGNING_KEY", KEY_HEX)
    m = parse_mission(mission_dict(3, rounds=8, signing_key_env="MAVSWARM_TEST_SIGNING_KEY"))
    try:
        code = run_mission(m, tmp_path, progress=False,
                           options=TwinOptions(land_wait_s=60.0, on_round=spoof))
    finally:
        stranger.close()
    s = summary(tmp_path)
    assert code == 0, s["message"]
    assert s["lost_ever"] == 0
    assert counters.get("rx_foreign_address", 0) >= 2900  # a few may be lost by the kernel


def _who_gets_telemetry(key: bytes | None) -> tuple[int, int]:
    """A talks first (signed when there is a key); then B sends 50 unsigned heartbeats and
    one wrongly signed one. Datagrams A and B then get from the vehicle, in 1.5 s."""
    import select

    cfg = FleetConfig(count=1, listen_ports=[0], send_ports=[None], lockstep=True,
                      signing_key=key, seed=1)
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for sock in (a, b):
        sock.bind(("127.0.0.1", 0))
    first = Link(src_system=255, src_component=190, signing_key=key)
    unsigned = Link(src_system=255, src_component=190)
    hb = mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
    got = {a: 0, b: 0}
    try:
        with Fleet(cfg) as fleet:
            dest = fleet.endpoint(0)
            a.sendto(first.pack(hb), dest)
            time.sleep(0.3)
            for _ in range(50):
                b.sendto(unsigned.pack(hb), dest)
            b.sendto(Link(src_system=255, src_component=190,
                          signing_key=bytes(32)).pack(hb), dest)
            time.sleep(0.2)
            for sock in (a, b):  # what arrived before B's frames were read does not count
                while select.select([sock], [], [], 0)[0]:
                    sock.recv(65535)
            end = time.monotonic() + 1.5
            while time.monotonic() < end:
                for sock in select.select([a, b], [], [], 0.1)[0]:
                    sock.recv(65535)
                    got[sock] += 1
    finally:
        a.close()
        b.close()
    return got[a], got[b]


@pytest.mark.timeout(60)
def test_under_signing_an_unsigned_heartbeat_never_moves_where_a_vehicle_sends():
    got_a, got_b = _who_gets_telemetry(bytes.fromhex(KEY_HEX))
    assert got_a > 10 and got_b == 0
    got_a, got_b = _who_gets_telemetry(None)  # the control: unsigned udpin answers the last
    assert got_a == 0 and got_b > 10


@pytest.mark.timeout(60)
def test_frames_from_another_component_of_the_vehicle_do_not_move_its_twin():
    """A forged GLOBAL_POSITION_INT from sysid 1, compid 2 (valid CRC) is dropped and counted;
    the autopilot's own (compid 1) moves the twin."""
    import asyncio

    from mavswarm.twin.fleet_io import FleetIO
    from mavswarm.twin.link import Traffic
    from mavswarm.twin.vehicle_session import TWIN_DECODES, SessionConfig, VehicleSession

    port = free_port()
    session = VehicleSession(0, 1, SessionConfig())
    rounds = Traffic()
    io = FleetIO([(f"udpin:127.0.0.1:{port}", 1)], lambda i, m: session.handle(m, 0.0),
                 round_traffic=rounds, decode=TWIN_DECODES)
    pos = mavlink2.MAVLink_global_position_int_message(100, 473977420, 85455940, 500000,
                                                       12000, 0, 0, 0, 0)
    forged = Link(src_system=1, src_component=2).pack(pos)
    real = Link(src_system=1, src_component=1).pack(pos)
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    async def main() -> None:
        await io.open()
        try:
            sender.sendto(forged, ("127.0.0.1", port))
            for _ in range(100):
                if rounds.drops:
                    break
                await asyncio.sleep(0.01)
            assert session.tel.pos_boot_ms == -1  # the twin did not move
            sender.sendto(real, ("127.0.0.1", port))
            for _ in range(100):
                if session.tel.pos_boot_ms == 100:
                    break
                await asyncio.sleep(0.01)
        finally:
            io.close()
            sender.close()

    asyncio.run(main())
    assert rounds.drops == {"foreign_compid": 1}
    assert session.tel.pos_boot_ms == 100 and abs(session.tel.rel_alt_m - 12.0) < 1e-9
