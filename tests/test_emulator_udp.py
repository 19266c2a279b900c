"""The fleet over real UDP on 127.0.0.1 (free ports only): layouts, handshakes, timing, faults."""

from __future__ import annotations

import math
import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from sim_backend import px4
from sim_backend.client import MavClient, free_udp_port
from sim_backend.control import ControlServer, execute
from sim_backend.fleet import Fleet, FleetConfig

pytestmark = pytest.mark.timeout(120)


def udpin_fleet(n: int = 1, **kw) -> Fleet:
    return Fleet(FleetConfig(count=n, listen_ports=[0] * n, send_ports=[None] * n, **kw))


def count(msgs: list, kind: str) -> int:
    return sum(m.get_type() == kind for m in msgs)


def wait_until(pred, timeout_s: float = 10.0, what: str = "condition") -> None:
    end = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


def fly_up(c: MavClient, fleet: Fleet, i: int = 0, alt: float = 2.5) -> None:
    assert c.command(400, 1).result == 0
    assert c.command(22).result == 0
    wait_until(lambda: fleet.state(i)["mode"] == "AUTO.LOITER"
               and fleet.state(i)["up_m"] > alt - 0.1, what="take-off")


def test_px4_layout_on_free_ports() -> None:
    with MavClient(None) as c:
        cfg = FleetConfig(count=1, listen_ports=[0], send_ports=[c.port])
        with Fleet(cfg) as fleet:
            hb = c.wait("HEARTBEAT", 3.0)  # the vehicle sends first, as PX4 does
            assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
            assert c.endpoint == fleet.endpoint(0)  # it sends from its listen socket
            assert fleet.send_port(0) == c.port
            assert c.command(400, 1).result == 0
        port = fleet.endpoint(0)[1]
        fleet.stop()  # idempotent
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", port))  # the fleet closed its socket


def test_udpin_answers_whoever_talked_last() -> None:
    with udpin_fleet() as fleet, MavClient(fleet.endpoint(0)) as a, \
            MavClient(fleet.endpoint(0)) as b:
        assert a.poll(0.5) == []  # nobody talked yet: silent
        a.heartbeat()
        a.wait("HEARTBEAT", 3.0)
        b.heartbeat()
        b.wait("HEARTBEAT", 3.0)
        a.poll(0.3)
        a.inbox.clear()
        assert count(a.poll(0.5), "GLOBAL_POSITION_INT") == 0


def test_many_vehicles_distinct_sysids_and_ports() -> None:
    n = 40
    with udpin_fleet(n) as fleet:
        ports = {fleet.endpoint(i)[1] for i in range(n)}
        assert len(ports) == n
        for i in (0, 17, 39):
            with MavClient(fleet.endpoint(i)) as c:
                ack = c.command(512, 148, target=i + 1)
                assert ack.result == 0 and ack.get_srcSystem() == i + 1


def test_offboard_over_udp_rejection_stream_and_wall_clock_timeout() -> None:
    with udpin_fleet(speed_factor=10.0) as fleet, MavClient(fleet.endpoint(0)) as c:
        c.heartbeat()
        fly_up(c, fleet)
        assert c.command(176, 129, 6, 0).result == 1  # no stream: TEMPORARILY_REJECTED
        for _ in range(5):
            c.setpoint_local(5.0, 0.0, -3.0)
            time.sleep(0.05)
        assert c.command(176, 129, 6, 0).result == 0
        end = time.monotonic() + 1.5
        while time.monotonic() < end:  # 5 Hz wall-clock stream = 0.5 Hz sim at speed 10
            c.setpoint_local(5.0, 0.0, -3.0)
            time.sleep(0.2)
        assert fleet.state(0)["mode"] == "OFFBOARD"
        assert fleet.state(0)["pos_ne_m"] == pytest.approx((5.0, 0.0), abs=0.05)
        c.setpoint_local(5.0, 0.0, -3.0)
        t_stop = time.monotonic()
        time.sleep(0.6)  # 6 s of sim time, but COM_OF_LOSS_T = 1 s wall-clock
        assert fleet.state(0)["mode"] == "OFFBOARD"
        wait_until(lambda: fleet.state(0)["mode"] == "AUTO.LOITER", 3.0, "HOLD")
        assert 0.85 < time.monotonic() - t_stop < 2.0
        texts = [m.text for m in c.poll(0.3) + c.inbox if m.get_type() == "STATUSTEXT"]
        assert any("offboard" in t for t in texts)


def test_lockstep_runs_fast_and_keeps_wall_clock_heartbeats() -> None:
    with udpin_fleet(lockstep=True) as fleet, MavClient(fleet.endpoint(0)) as c:
        c.heartbeat()
        t0, s0 = time.monotonic(), fleet.sim_time_s
        msgs = c.poll(1.0)
        ratio = (fleet.sim_time_s - s0) / (time.monotonic() - t0)
        assert ratio > 3.0
        assert count(msgs, "HEARTBEAT") >= 2
        assert c.command(400, 1).result == 0


def test_request_message_params_mission_ftp_over_udp() -> None:
    with udpin_fleet(speed_factor=2.0) as fleet, MavClient(fleet.endpoint(0)) as c:
        c.command(512, 242)
        home = c.wait("HOME_POSITION")
        assert (home.latitude, home.longitude) == (473977420, 85455940)
        c.command(512, 251)
        chem = c.wait("NAMED_VALUE_FLOAT")
        assert chem.name == "CHEM" and chem.value > 0
        c.send(mavlink.MAVLink_param_request_list_message(1, 1))
        names = {c.wait("PARAM_VALUE").param_id for _ in range(len(px4.PARAM_SPECS))}
        assert names == set(px4.PARAM_INDEX)
        c.send(mavlink.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", 4.0, 9))
        assert c.wait("PARAM_VALUE").param_value == 4.0
        c.send(mavlink.MAVLink_mission_request_list_message(1, 1, 0))
        assert c.wait("MISSION_COUNT").count == 0
        c.send(mavlink.MAVLink_file_transfer_protocol_message(0, 1, 1, [0, 0, 0, 4] + [0] * 247))
        assert c.wait("FILE_TRANSFER_PROTOCOL").payload[3] == 129
        assert fleet.counters(0)["rx_FILE_TRANSFER_PROTOCOL"] == 1


def test_fault_kill_and_revive() -> None:
    with udpin_fleet(speed_factor=4.0) as fleet, MavClient(fleet.endpoint(0)) as c:
        c.heartbeat()
        c.wait("HEARTBEAT")
        fleet.kill(0)
        c.poll(0.1)
        assert c.poll(0.6) == []
        assert c.command(400, 1, ack=False) is None
        time.sleep(0.2)
        assert fleet.counters(0)["rx_dropped_fault"] >= 1 and not fleet.state(0)["armed"]
        assert fleet.state(0)["killed"]
        fleet.revive(0)
        c.wait("HEARTBEAT", 3.0)
        assert c.command(400, 1).result == 0


def test_fault_cut_link_for_sim_seconds() -> None:
    with udpin_fleet(speed_factor=5.0) as fleet, MavClient(fleet.endpoint(0)) as c:
        c.heartbeat()
        c.wait("GLOBAL_POSITION_INT")
        t_cut = fleet.sim_time_s
        fleet.cut_link(0, 4.0)  # 4 s sim = 0.8 s wall
        c.poll(0.05)
        c.inbox.clear()
        c.wait("GLOBAL_POSITION_INT", 3.0)
        gap = fleet.sim_time_s - t_cut
        assert 3.5 < gap < 6.0


def test_fault_drop_fraction() -> None:
    with udpin_fleet(speed_factor=5.0, stream_rates_hz={"GLOBAL_POSITION_INT": 50.0}) as fleet, \
            MavClient(fleet.endpoint(0)) as c:
        c.heartbeat()
        c.wait("HEARTBEAT")
        fleet.drop_fraction(0, 0.5)
        c.poll(0.1)
        s0 = fleet.sim_time_s
        n = count(c.poll(1.0), "GLOBAL_POSITION_INT")
        expected = 50.0 * (fleet.sim_time_s - s0)
        assert 0.3 * expected < n < 0.75 * expected  # about half, generous margin
        fleet.drop_fraction(0, 0.0)
        assert fleet.counters(0)["tx_dropped_fault"] > 0
        with pytest.raises(ValueError):
            fleet.drop_fraction(0, 1.5)


def test_fault_sensor_fail() -> None:
    with udpin_fleet(speed_factor=5.0) as fleet, MavClient(fleet.endpoint(0)) as c:
        c.heartbeat()
        c.wait("NAMED_VALUE_FLOAT", 3.0)
        fleet.fail_sensor(0)
        c.poll(0.1)
        assert count(c.poll(0.8), "NAMED_VALUE_FLOAT") == 0
        assert c.command(512, 251).result == 4
        fleet.fail_sensor(0, failed=False)
        c.wait("NAMED_VALUE_FLOAT", 3.0)


def test_signing_over_udp() -> None:
    key = bytes(range(1, 33))
    with udpin_fleet(signing_key=key) as fleet, MavClient(fleet.endpoint(0)) as plain, \
            MavClient(fleet.endpoint(0), signing_key=key) as signed:
        plain.heartbeat()  # unsigned heartbeats are accepted (address learnt)
        assert plain.command(400, 1, ack=False) is None
        plain.setpoint_local(1.0, 2.0, -3.0)
        time.sleep(0.3)
        c = fleet.counters(0)
        assert c["unsigned"] == 2 and not fleet.state(0)["armed"]
        ack = signed.command(400, 1)
        assert ack.result == 0 and ack.get_signed()
        assert all(m.get_signed() for m in signed.poll(1.1))
        assert fleet.state(0)["armed"]


def test_control_socket_commands() -> None:
    with udpin_fleet(2) as fleet:
        assert execute(fleet, "kill 1").startswith("ok")
        assert fleet.state(1)["killed"]
        assert execute(fleet, "revive 1") == "ok revive 1"
        assert execute(fleet, "cut 0 2.5") == "ok cut 0 2.5"
        assert execute(fleet, "drop 1 0.25") == "ok drop 1 0.25"
        assert execute(fleet, "sensor 0 fail") == "ok sensor 0 fail"
        assert not fleet.state(0)["sensor_ok"]
        assert '"mode": "AUTO.LOITER"' in execute(fleet, "state 0")
        for bad in ("kill 9", "drop 0 2", "explode 1", "", "cut x 1", "sensor 0 maybe"):
            assert execute(fleet, bad).startswith("error")
        server = ControlServer(fleet)
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.settimeout(2.0)
                s.sendto(b"ping", ("127.0.0.1", server.port))
                server.serve_once(1.0)
                assert s.recv(100).startswith(b"ok pong")
        finally:
            server.close()


def test_fixed_send_port_needs_no_contact_and_sends_to_it() -> None:
    port = free_udp_port()
    cfg = FleetConfig(count=1, listen_ports=[0], send_ports=[port], speed_factor=3.0)
    with MavClient(None, port=port) as c, Fleet(cfg):
        msgs = c.poll(1.0)
        assert count(msgs, "HEARTBEAT") >= 2
        assert count(msgs, "GLOBAL_POSITION_INT") >= 20
        assert math.isclose(c.wait("GLOBAL_POSITION_INT").lat, 473977420, abs_tol=1)


def test_slow_speed_factor_keeps_a_wall_clock_heartbeat() -> None:
    with udpin_fleet(speed_factor=0.25) as fleet, MavClient(fleet.endpoint(0)) as c:
        c.heartbeat()
        c.wait("HEARTBEAT", 3.0)
        t0 = time.monotonic()
        n = count(c.poll(3.2), "HEARTBEAT")
        assert n >= 2  # sim time alone would give one every 4 s; MAVSDK times out after 3 s
        assert fleet.sim_time_s < (time.monotonic() - t0) * 0.25 + 1.0


def test_px4_layout_locks_onto_the_first_sender() -> None:
    with MavClient(None) as default, MavClient(None) as first, MavClient(None) as late:
        cfg = FleetConfig(count=1, listen_ports=[0], send_ports=[default.port], speed_factor=2.0)
        with Fleet(cfg) as fleet:
            default.wait("HEARTBEAT", 3.0)
            first.endpoint = late.endpoint = fleet.endpoint(0)
            first.heartbeat()
            first.wait("HEARTBEAT", 3.0)  # PX4 switched to the first client that talked
            default.poll(0.2)
            assert count(default.poll(0.5), "HEARTBEAT") == 0
            late.heartbeat()
            assert late.command(400, 1, ack=False) is None
            assert count(late.poll(0.6), "COMMAND_ACK") == 0  # executed, but not answered
            assert fleet.state(0)["armed"]
            assert count(first.poll(0.5), "GLOBAL_POSITION_INT") > 0


def test_stop_joins_the_thread_and_restart_is_refused() -> None:
    import threading

    before = threading.active_count()
    fleet = udpin_fleet(5).start()
    assert threading.active_count() == before + 1
    fleet.stop()
    fleet.stop()
    assert threading.active_count() == before
    with pytest.raises(RuntimeError, match="stopped"):
        fleet.start()
    assert fleet.state(0)["mode"] == "AUTO.LOITER"  # still inspectable after stop


def test_coupled_fleet_flies_offboard_setpoints_only_in_the_rounds_jumps() -> None:
    """Client-coupled lockstep: a climb runs paced between rounds, but a vehicle in OFFBOARD
    moves only when its round's ADVANCE comes (`advance_round`): a setpoint read earlier
    must not start a paced chunk of its own (that flew part of the fleet early and sent its
    telemetry twice per round)."""
    with udpin_fleet(lockstep=True, coupled=True) as fleet, MavClient(fleet.endpoint(0)) as c:
        c.heartbeat()
        fly_up(c, fleet)  # paced between rounds: the climb runs without any ADVANCE
        up = fleet.state(0)["up_m"]
        c.setpoint_local(0.0, 0.0, -up)
        wait_until(lambda: c.command(176, 129, 6, 0).result == 0, 5.0, "OFFBOARD accepted")
        assert fleet.state(0)["mode"] == "OFFBOARD"
        t_sim = fleet.sim_time_s
        for _ in range(5):  # a new target 20 m north, streamed for 0.5 s of wall time
            c.setpoint_local(20.0, 0.0, -up)
            time.sleep(0.1)
        assert fleet.state(0)["pos_ne_m"] == pytest.approx((0.0, 0.0), abs=0.05)
        assert fleet.sim_time_s == pytest.approx(t_sim, abs=1e-9)  # time stood still
        fleet.advance_round()
        assert fleet.state(0)["pos_ne_m"] == pytest.approx((20.0, 0.0), abs=0.05)
        assert fleet.state(0)["mode"] == "OFFBOARD"
