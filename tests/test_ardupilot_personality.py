"""ArduPilot without sockets: the shared per-autopilot tables, the emulator's ArduCopter
personality (engine only, on its simulated clock), and the twin session's ArduPilot sequence
against it (in memory, no sleeping)."""

from __future__ import annotations

import math
import struct
from collections import Counter

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mavswarm import autopilots as ap
from mavswarm.twin.link import Link
from mavswarm.twin.vehicle_session import Phase, SessionConfig
from sim_backend.config import FleetConfig
from sim_backend.engine import Engine
from tests.test_twin_session import ORIGIN, Pipe

GCS = mavlink2.MAVLink(None, 255, 190)


def test_tables_detect_and_encode():
    assert ap.detect(3) is ap.ARDUPILOT and ap.detect(12) is ap.PX4 and ap.detect(0) is ap.PX4
    px4, cop = ap.PX4, ap.ARDUPILOT
    assert px4.custom_mode(ap.PX4_LAND) == (4 << 16) | (6 << 24)
    assert px4.split_mode(px4.custom_mode(ap.PX4_OFFBOARD)) == ap.PX4_OFFBOARD
    assert cop.custom_mode(ap.AC_GUIDED) == 4 and cop.split_mode(9) == ap.AC_LAND
    assert cop.mode_by_name("brake") == 17 and px4.mode_by_name("auto.land") == ap.PX4_LAND
    assert px4.set_mode_params(ap.PX4_OFFBOARD, 128) == (129, 6, 0)
    assert cop.set_mode_params(ap.AC_LAND) == (1, 9, 0.0)
    # PX4 carries an INT32 5 as its bytes in the float field; ArduPilot as the float 5.0
    assert px4.encode_param(5, ap.PARAM_INT32) == struct.unpack("<f", struct.pack("<i", 5))[0]
    assert cop.encode_param(5, ap.PARAM_INT8) == 5.0 == cop.decode_param(5.0, ap.PARAM_INT8)
    assert px4.takeoff_p7(488.0, 10.0) == 498.0 and cop.takeoff_p7(584.0, 10.0) == 10.0
    assert math.isnan(px4.pad((1,))[1]) and cop.pad((1,)) == (1.0,) + (0.0,) * 6


class Copter:
    """One emulated ArduCopter (engine only) and a GCS talking to it."""

    def __init__(self, **cfg) -> None:
        self.e = Engine(FleetConfig(count=1, autopilot="ardupilot", origin=ORIGIN,
                                    listen_ports=[0], send_ports=[None], **cfg))
        self.rx = Link(expected_sysid=1)
        self.got: list = []

    def send(self, msg) -> list:
        replies, _ = self.e.receive(0, msg.pack(GCS))
        out = [m for g in replies for m in self.rx.receive(g)]
        self.got += out
        return out

    def cmd(self, command: int, *p: float) -> int:
        p = tuple(p) + (0.0,) * (7 - len(p))
        acks = [m for m in self.send(mavlink2.MAVLink_command_long_message(
            1, 1, command, 0, *p)) if m.get_type() == "COMMAND_ACK"]
        return acks[0].result

    def run(self, seconds: float) -> None:
        for _ in range(int(seconds * self.e.cfg.physics_hz)):
            for _, g in self.e.tick(self.e.now_s):
                self.got += self.rx.receive(g)

    @property
    def a(self):
        return self.e.arrays


def test_copter_identity_no_streams_readiness_and_auto_disarm():
    c = Copter(ready_delay_s=5.0)
    c.run(3.0)
    kinds = Counter(m.get_type() for m in c.got)
    assert set(kinds) == {"HEARTBEAT"}  # nothing else until asked
    hb = next(m for m in c.got if m.get_type() == "HEARTBEAT")
    assert (hb.autopilot, hb.type, hb.custom_mode) == (3, 2, ap.AC_STABILIZE)
    assert c.cmd(400, 1) == mavlink2.MAV_RESULT_FAILED  # not ready yet
    assert any(m.get_type() == "STATUSTEXT" and m.text.startswith("PreArm") for m in c.got)
    c.run(2.5)
    assert any(m.get_type() == "STATUSTEXT" and "using GPS" in m.text for m in c.got)
    assert c.cmd(400, 1) == 0 and c.e.vehicles[0].armed  # arming in STABILIZE is allowed
    assert c.cmd(22, 0, 0, 0, 0, 0, 0, 5.0) == mavlink2.MAV_RESULT_FAILED  # not in GUIDED
    c.run(9.0)
    assert c.e.vehicles[0].armed
    c.run(1.5)
    assert not c.e.vehicles[0].armed  # DISARM_DELAY (10 s) on the ground
    # parameters travel as plain floats
    pv = [m for m in c.send(mavlink2.MAVLink_param_request_read_message(
        1, 1, b"FS_GCS_ENABLE", -1)) if m.get_type() == "PARAM_VALUE"][0]
    assert (pv.param_value, pv.param_type) == (0.0, ap.PARAM_INT8)
    # REQUEST_DATA_STREAM(POSITION, 4 Hz) starts GLOBAL_POSITION_INT
    c.got.clear()
    c.send(mavlink2.MAVLink_request_data_stream_message(1, 1, 6, 4, 1))
    c.run(5.0)
    n = sum(m.get_type() == "GLOBAL_POSITION_INT" for m in c.got)
    assert 16 <= n <= 24


def test_copter_guided_takeoff_hold_brake_and_land():
    c = Copter(ready_delay_s=1.0)
    c.run(1.5)
    assert c.cmd(176, 1, ap.AC_GUIDED) == 0 and c.cmd(400, 1) == 0
    assert c.cmd(22, 0, 0, 0, 0, 0, 0, 6.0) == 0  # metres above home
    c.run(5.0)
    v = c.e.vehicles[0]
    assert abs(v.height_m - 6.0) < 0.1 and int(c.a.custom_mode[0]) == ap.AC_GUIDED
    home = c.e.vehicles[0].a.home_m[0]
    lat, lon = ORIGIN[0] + 20.0 / 111_195.0, ORIGIN[1]
    sp = mavlink2.MAVLink_set_position_target_global_int_message(
        0, 1, 1, 5, 3576, int(lat * 1e7), int(lon * 1e7), ORIGIN[2] + home[2] + 8.0,
        0, 0, 0, 0, 0, 0, 0, 0)
    c.send(sp)  # sent once: GUIDED holds it indefinitely
    c.run(40.0)
    n, e, u = v.pos_m
    assert abs(n - 20.0) < 0.5 and abs(e) < 0.5 and abs(u - home[2] - 8.0) < 0.2
    assert v.armed and int(c.a.custom_mode[0]) == ap.AC_GUIDED
    assert c.cmd(176, 1, ap.AC_BRAKE) == 0
    c.send(mavlink2.MAVLink_set_position_target_global_int_message(
        0, 1, 1, 5, 3576, int((lat + 1e-4) * 1e7), int(lon * 1e7), sp.alt,
        0, 0, 0, 0, 0, 0, 0, 0))  # outside GUIDED: ignored, as ArduCopter
    c.run(3.0)
    assert abs(v.pos_m[0] - 20.0) < 0.5 and v.counts["ignored_setpoint"] == 1
    assert c.cmd(176, 1, ap.AC_LAND) == 0
    c.run(30.0)
    assert not v.armed and v.height_m < 0.05 and int(c.a.custom_mode[0]) == ap.AC_LAND
    assert c.cmd(400, 1) == mavlink2.MAV_RESULT_FAILED  # LAND is not armable


@pytest.mark.timeout(120)
def test_session_runs_the_ardupilot_sequence_against_the_copter_engine():
    """The same session class, ArduPilot detected: only the wanted streams asked for, the GCS
    failsafe set and confirmed, GUIDED before ARM, NAV_TAKEOFF in metres above home, READY
    without OFFBOARD, no setpoint re-stream, landing by DO_SET_MODE LAND to disarmed."""
    streams = ((33, 5.0), (1, 1.0), (245, 1.0), (30, 0.0), (24, 0.0))
    cfg = SessionConfig(layer_alt_m=6.0, streams=streams, setpoint_rate_hz=10.0,
                        virtual_sensor=True)
    pipe = Pipe(1, cfg, autopilot="ardupilot", ready_delay_s=8.0)
    s = pipe.sessions[0]
    sent: list = []
    seen: Counter = Counter()
    orig = pipe._to_vehicle

    def to_vehicle(i, data, t):
        sent.extend((t, m) for m in Link().receive(data))
        orig(i, data, t)
    pipe._to_vehicle = to_vehicle
    rx = pipe.sessions[0].handle

    def handle(m, now):
        seen[m.id] += 1
        rx(m, now)
    s.handle = handle

    def ready() -> bool:
        s.check_streams({mid: seen[mid] for mid in s.watched_streams}, pipe.engine.now_s)
        return s.phase is Phase.READY
    assert pipe.run_until(ready, 60.0)
    assert s.ap is ap.ARDUPILOT and s.tel.mode == ap.AC_GUIDED
    cmds = [(t, m.command, m.param1, m.param2, m.param7) for t, m in sent
            if m.get_type() == "COMMAND_LONG"]
    intervals = sorted(int(p1) for _, c, p1, _, _ in cmds if c == 511)
    assert intervals == [1, 33, 245]  # nothing turned off: nothing flows unasked
    sets = {m.param_id: m.param_value for _, m in sent if m.get_type() == "PARAM_SET"}
    assert sets == {"SYSID_MYGCS": 255.0, "FS_GCS_ENABLE": 5.0}
    assert pipe.engine.vehicles[0].params["FS_GCS_ENABLE"] == 5.0
    order = [c for _, c, *_ in cmds if c in (176, 400, 22)]
    assert order[:3] == [176, 400, 22]  # GUIDED, ARM, NAV_TAKEOFF
    t_arm = next(t for t, c, p1, *_ in cmds if c == 400 and p1 == 1)
    assert t_arm >= 8.0  # not before the autopilot is ready
    assert next(p7 for _, c, _, _, p7 in cmds if c == 22) == 6.0
    n_sp = sum(m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT" for _, m in sent)
    target = (s.tel.lat_deg + 1e-4, s.tel.lon_deg)
    sp = s.begin_round(target, pipe.engine.now_s)
    pipe._to_vehicle(0, pipe.links[0].pack(sp), pipe.engine.now_s)
    assert pipe.run_until(lambda: s.report is not None, 30.0)
    assert sum(m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT" for _, m in sent) == n_sp + 1
    assert s.restreams == 0
    s.start_landing(pipe.engine.now_s)
    assert pipe.run_until(lambda: s.phase is Phase.DONE, 60.0)
    assert s.end_state() == "landed"
    land = [m for _, m in sent if m.get_type() == "COMMAND_LONG" and m.command == 176
            and m.param2 == ap.AC_LAND]
    assert land and not any(m.get_type() == "COMMAND_LONG" and m.command == 21 for _, m in sent)
    assert not pipe.engine.vehicles[0].armed and int(pipe.engine.arrays.custom_mode[0]) == 9
