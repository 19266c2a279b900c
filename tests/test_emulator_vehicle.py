"""The vehicle state machine without sockets: messages and the clock in, messages out.

A GCS-side pymavlink codec talks to `Engine` through an in-memory pipe; simulated time only
advances through `Engine.tick`, so every timeout is tested without sleeping.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from mavswarm.geodesy import ne_to_latlon
from sim_backend import px4
from sim_backend.config import FleetConfig
from sim_backend.engine import Engine
from sim_backend.sensor import distance_estimate

NAN = math.nan
ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4


class Pipe:
    """In-memory GCS <-> engine link; `loss` maps sim time to the loss clock."""

    def __init__(self, loss: Callable[[float], float] | None = None, **kw) -> None:
        self.e = Engine(FleetConfig(**kw))
        self.gcs = mavlink.MAVLink(None, 245, 190)
        self.gcs.robust_parsing = True
        self.loss = loss or (lambda t: t)
        self.log: list = []

    def decode(self, grams: list[bytes]) -> list:
        out = []
        for g in grams:
            out += [m for m in self.gcs.parse_buffer(g) or [] if m.get_type() != "BAD_DATA"]
        return out

    def send(self, msg, i: int = 0) -> list:
        frame = msg.pack(self.gcs)
        self.gcs.seq = (self.gcs.seq + 1) % 256
        grams, _ = self.e.receive(i, frame, self.loss(self.e.now_s))
        return self.decode(grams)

    def cmd(self, command: int, *p: float, i: int = 0, target: int | None = None) -> list:
        p = list(p) + [NAN] * (7 - len(p))
        t = self.e.arrays.sysid[i] if target is None else target
        return self.send(mavlink.MAVLink_command_long_message(int(t), 1, command, 0, *p), i)

    def result(self, command: int, *p: float, i: int = 0) -> int:
        acks = [m for m in self.cmd(command, *p, i=i) if m.get_type() == "COMMAND_ACK"]
        assert len(acks) == 1 and acks[0].command == command
        assert (acks[0].target_system, acks[0].target_component) == (245, 190)
        return acks[0].result

    def run(self, seconds: float, each: Callable[[], None] | None = None) -> list:
        out = []
        for _ in range(round(seconds / self.e.dt_s)):
            if each is not None:
                each()
            for i, g in self.e.tick(self.loss(self.e.now_s)):
                out += [(i, m) for m in self.decode([g])]
        self.log += out
        return out

    def sp(self, n: float, e: float, d: float, i: int = 0, mask: int = 0x9F8, frame: int = 1):
        return self.send(mavlink.MAVLink_set_position_target_local_ned_message(
            0, int(self.e.arrays.sysid[i]), 1, frame, mask, n, e, d, 0, 0, 0, 0, 0, 0, 0, 0), i)

    def stream(self, n: float, e: float, d: float, every_s: float = 0.1):
        k = max(1, round(every_s / self.e.dt_s))
        state = {"t": 0}

        def each() -> None:
            if state["t"] % k == 0:
                self.sp(n, e, d)
            state["t"] += 1
        return each

    def v(self, i: int = 0):
        return self.e.vehicles[i]

    def pos(self, i: int = 0) -> np.ndarray:
        return self.e.arrays.bodies.pos_m[i]

    def last(self, kind: str, out: list | None = None):
        msgs = [m for _, m in (out if out is not None else self.log) if m.get_type() == kind]
        return msgs[-1] if msgs else None


def airborne(p: Pipe, alt: float = 2.5) -> None:
    assert p.result(400, 1) == ACCEPTED
    assert p.result(22) == ACCEPTED
    p.run(alt / 1.5 + 1.0)
    assert p.v().mode == px4.HOLD


def test_boot_heartbeat_and_sys_status() -> None:
    p = Pipe()
    out = p.run(1.1)
    hb = p.last("HEARTBEAT", out)
    assert (hb.type, hb.autopilot, hb.base_mode, hb.system_status) == (2, 12, 1, 3)
    assert hb.custom_mode == px4.custom_mode(4, 3)
    assert p.last("HEARTBEAT", out).get_srcComponent() == 1
    ss = p.last("SYS_STATUS", out)
    for field in ("present", "enabled", "health"):
        assert getattr(ss, "onboard_control_sensors_" + field) & 0x10000027 == 0x10000027
    assert p.last("EXTENDED_SYS_STATE", out).landed_state == px4.LANDED_ON_GROUND
    gpi = p.last("GLOBAL_POSITION_INT", out)
    assert (gpi.lat, gpi.lon, gpi.alt) == (473977420, 85455940, 488000)
    kinds = {m.get_type() for _, m in out}
    assert {"LOCAL_POSITION_NED", "ATTITUDE", "GPS_RAW_INT", "NAMED_VALUE_FLOAT"} <= kinds


def test_arm_is_idempotent_and_shows_in_heartbeat() -> None:
    p = Pipe()
    assert p.result(400, 1) == ACCEPTED
    assert p.result(400, 1) == ACCEPTED
    hb = p.last("HEARTBEAT", p.run(1.1))
    assert hb.base_mode == 129 and hb.system_status == 4
    assert p.result(400, 0) == ACCEPTED
    assert p.result(400, 0) == ACCEPTED
    assert not p.v().armed


def test_takeoff_nan_params_climb_to_mis_takeoff_alt() -> None:
    p = Pipe()
    assert p.result(22) == DENIED  # not armed
    p.result(400, 1)
    assert p.result(22) == ACCEPTED
    out = p.run(0.5)
    assert p.last("HEARTBEAT", out) is None or p.v().mode == px4.TAKEOFF
    assert p.last("EXTENDED_SYS_STATE", p.run(1.0)).landed_state == px4.LANDED_TAKEOFF
    assert p.result(22) == ACCEPTED  # resend: same target
    out = p.run(2.0)
    assert p.v().mode == px4.HOLD
    assert p.pos()[2] == pytest.approx(2.5, abs=0.05)
    assert p.last("EXTENDED_SYS_STATE", p.run(1.0)).landed_state == px4.LANDED_IN_AIR
    assert p.last("HEARTBEAT").custom_mode == px4.custom_mode(4, 3)


@pytest.mark.parametrize("p7,expected", [(NAN, 5.0), (5.0, 5.0), (488.0 + 7.0, 7.0)])
def test_takeoff_altitude_sources(p7: float, expected: float) -> None:
    p = Pipe()
    out = p.send(mavlink.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", 5.0, 9))
    assert out[0].get_type() == "PARAM_VALUE" and out[0].param_value == 5.0
    p.result(400, 1)
    assert p.result(22, NAN, NAN, NAN, NAN, NAN, NAN, p7) == ACCEPTED
    p.run(6.0)
    assert p.pos()[2] == pytest.approx(expected, abs=0.05)


def test_offboard_rejected_without_stream_then_accepted_and_times_out() -> None:
    p = Pipe()
    airborne(p)
    assert p.result(176, 129, 6, 0) == TEMP_REJECTED
    assert p.v().mode == px4.HOLD
    p.run(0.5, p.stream(10.0, 5.0, -4.0))
    assert p.v().counts["ignored_setpoint"] >= 4  # not in OFFBOARD yet: ignored, counted
    assert p.result(176, 1, 6, 0) == ACCEPTED  # MAVProxy's param1 = 1 (no armed bit)
    assert p.result(176, 129, 6, 0) == ACCEPTED  # resend
    p.run(4.0, p.stream(10.0, 5.0, -4.0))
    assert p.pos() == pytest.approx([10.0, 5.0, 4.0], abs=0.01)
    assert p.last("HEARTBEAT").custom_mode == 393216
    tgt = p.last("POSITION_TARGET_LOCAL_NED")
    assert (tgt.x, tgt.y, tgt.z) == pytest.approx((10.0, 5.0, -4.0))
    p.run(0.9)
    assert p.v().mode == px4.OFFBOARD  # within COM_OF_LOSS_T = 1 s
    out = p.run(0.3)
    assert p.v().mode == px4.HOLD
    assert "offboard signal lost" in p.last("STATUSTEXT", out).text
    assert p.pos() == pytest.approx([10.0, 5.0, 4.0], abs=0.01)


def test_offboard_loss_timeout_runs_on_the_loss_clock() -> None:
    p = Pipe(loss=lambda t: t / 10.0)  # speed factor 10: 1 s of loss clock = 10 s sim
    airborne(p)
    p.run(0.2, p.stream(0.0, 0.0, -2.5, every_s=0.5))
    assert p.result(176, 129, 6, 0) == ACCEPTED
    p.run(5.0, p.stream(0.0, 0.0, -2.5, every_s=5.0))
    assert p.v().mode == px4.OFFBOARD
    p.run(11.0)
    assert p.v().mode == px4.HOLD


def test_arm_in_offboard_flies_to_the_setpoint() -> None:
    p = Pipe()
    p.run(0.3, p.stream(0.0, 0.0, -4.0))
    assert p.result(176, 129, 6, 0) == ACCEPTED
    assert p.result(400, 1) == ACCEPTED
    p.run(3.0, p.stream(0.0, 0.0, -4.0))
    assert p.pos()[2] == pytest.approx(4.0, abs=0.01)
    p.run(1.5)
    assert p.v().mode == px4.HOLD
    p2 = Pipe()
    p2.run(0.3, p2.stream(0.0, 0.0, -4.0))
    p2.result(176, 129, 6, 0)
    p2.run(2.0)
    assert p2.result(400, 1) == DENIED  # OFFBOARD without a stream: arming refused


def test_mode_numbers_and_denied_modes() -> None:
    p = Pipe()
    airborne(p)
    assert p.result(176, 129, 3, 0) == ACCEPTED
    assert p.last("HEARTBEAT", p.run(1.1)).custom_mode == 196608
    assert p.result(176, 1, 4, 3) == ACCEPTED
    assert p.last("HEARTBEAT", p.run(1.1)).custom_mode == 50593792
    assert p.result(176, 1, 1, 0) == DENIED  # MANUAL: no RC
    assert p.result(176, 0, 4, 3) == DENIED  # custom flag missing
    assert p.result(176, NAN, NAN, NAN) == DENIED
    assert p.result(176, 1, 4, 6) == ACCEPTED
    assert p.last("HEARTBEAT", p.run(1.1)).custom_mode == 100925440


def test_land_touchdown_auto_disarm_and_disarm_ack() -> None:
    p = Pipe()
    airborne(p)
    assert p.result(400, 0) == DENIED  # in the air
    assert p.result(21) == ACCEPTED
    assert p.result(21) == ACCEPTED
    assert p.last("EXTENDED_SYS_STATE", p.run(1.5)).landed_state == px4.LANDED_LANDING
    out = p.run(4.0)
    texts = [m.text for _, m in out if m.get_type() == "STATUSTEXT"]
    assert "Landing detected" in texts
    assert p.v().armed  # COM_DISARM_LAND = 2 s
    out = p.run(2.0)
    assert not p.v().armed and p.v().mode == px4.HOLD
    assert "Disarmed by landing" in [m.text for _, m in out if m.get_type() == "STATUSTEXT"]
    assert p.result(400, 0) == ACCEPTED


def test_rtl_returns_home_and_lands() -> None:
    p = Pipe()
    p.send(mavlink.MAVLink_param_set_message(1, 1, b"RTL_RETURN_ALT", 6.0, 9))
    airborne(p)
    lat, lon = ne_to_latlon(20.0, 0.0, p.e.arrays.origin)
    ack = p.send(mavlink.MAVLink_command_int_message(
        1, 1, 6, 192, 0, 0, -1, 0, 0, NAN, int(lat * 1e7), int(lon * 1e7), 4.0))
    assert ack[0].result == ACCEPTED
    p.run(6.0)
    assert p.pos() == pytest.approx([20.0, 0.0, 4.0], abs=0.05)
    assert p.result(20) == ACCEPTED
    assert p.v().mode == px4.RTL
    p.run(18.0)
    assert p.pos() == pytest.approx([0.0, 0.0, 0.0], abs=0.05)
    assert not p.v().armed


def test_request_message_and_message_interval() -> None:
    p = Pipe()
    p.run(2.0)
    out = p.cmd(512, 251)
    assert [m.get_type() for m in out] == ["COMMAND_ACK", "NAMED_VALUE_FLOAT"]
    assert out[1].name == "CHEM" and out[1].time_boot_ms == 2000
    for mid, kind in ((242, "HOME_POSITION"), (148, "AUTOPILOT_VERSION"),
                      (49, "GPS_GLOBAL_ORIGIN"), (245, "EXTENDED_SYS_STATE")):
        assert p.cmd(512, mid)[1].get_type() == kind
    assert p.cmd(512, 148)[1].capabilities & 0x2000
    assert p.result(512, 12345) == UNSUPPORTED
    assert p.result(511, 33, 20000) == ACCEPTED
    n = sum(m.get_type() == "GLOBAL_POSITION_INT" for _, m in p.run(1.0))
    assert 48 <= n <= 51
    assert p.result(511, 33, -1) == ACCEPTED
    assert not any(m.get_type() == "GLOBAL_POSITION_INT" for _, m in p.run(1.0))
    assert p.result(511, 33, 0) == ACCEPTED
    assert 9 <= sum(m.get_type() == "GLOBAL_POSITION_INT" for _, m in p.run(1.0)) <= 11
    assert p.result(511, 999, 1000) == DENIED
    p.e.arrays.sensor_ok[0] = False
    assert p.result(512, 251) == FAILED
    assert not any(m.get_type() == "NAMED_VALUE_FLOAT" for _, m in p.run(2.0))


def test_params_list_read_set() -> None:
    p = Pipe(sysids=[7])
    out = p.send(mavlink.MAVLink_param_request_list_message(7, 1))
    assert len(out) == len(px4.PARAM_SPECS)
    assert sorted(m.param_index for m in out) == list(range(len(out)))
    assert all(m.param_count == len(out) for m in out)
    byname = {m.param_id: m for m in out}
    assert px4.decode_param(byname["MAV_SYS_ID"].param_value, 6) == 7.0
    assert byname["MIS_TAKEOFF_ALT"].param_value == 2.5
    r = p.send(mavlink.MAVLink_param_request_read_message(7, 1, b"MPC_XY_CRUISE", -1))
    assert r[0].param_id == "MPC_XY_CRUISE" and r[0].param_value == 5.0
    k = px4.PARAM_INDEX["COM_OF_LOSS_T"]
    assert p.send(mavlink.MAVLink_param_request_read_message(7, 1, b"", k))[0].param_index == k
    wire = px4.encode_param(3, 6)
    r = p.send(mavlink.MAVLink_param_set_message(7, 1, b"NAV_DLL_ACT", wire, 6))
    assert px4.decode_param(r[0].param_value, 6) == 3.0
    r = p.send(mavlink.MAVLink_param_set_message(7, 1, b"MPC_XY_CRUISE", 500.0, 9))
    assert r[0].param_value == 5.0  # out of range: unchanged, echoed
    r = p.send(mavlink.MAVLink_param_set_message(7, 1, b"MPC_XY_CRUISE", NAN, 9))
    assert r[0].param_value == 5.0
    assert p.send(mavlink.MAVLink_param_set_message(7, 1, b"NO_SUCH", 1.0, 9)) == []
    assert p.send(mavlink.MAVLink_param_request_read_message(7, 1, b"", 999)) == []
    assert p.v().counts["bad_param"] == 4
    r = p.send(mavlink.MAVLink_param_set_message(7, 1, b"MPC_XY_CRUISE", 8.0, 9))
    assert r[0].param_value == 8.0 and p.e.arrays.bodies.h_speed_m_s[0] == 8.0


def test_mission_count_zero_ftp_nak_timesync() -> None:
    p = Pipe()
    out = p.send(mavlink.MAVLink_mission_request_list_message(1, 1, 0))
    assert out[0].get_type() == "MISSION_COUNT" and out[0].count == 0
    assert (out[0].target_system, out[0].target_component) == (245, 190)
    req = [7, 0, 0, 4, 16, 0, 0, 0, 0, 0, 0, 0] + list(b"@PARAM/param.pck") + [0] * 223
    out = p.send(mavlink.MAVLink_file_transfer_protocol_message(0, 1, 1, req))
    pl = out[0].payload
    assert out[0].get_type() == "FILE_TRANSFER_PROTOCOL"
    assert (pl[0], pl[3], pl[4], pl[5], pl[12]) == (8, 129, 1, 4, 10)
    out = p.send(mavlink.MAVLink_timesync_message(0, 123))
    assert out[0].ts1 == 123


def test_bad_addressing_and_unsupported() -> None:
    p = Pipe()
    assert p.cmd(400, 1, target=9) == []  # another sysid: no ACK
    assert p.v().counts["wrong_target"] == 1
    assert p.result(400, 1) == ACCEPTED
    assert p.result(31000) == UNSUPPORTED
    p.sp(1, 2, 3, frame=7)
    p.sp(NAN, 2, 3)
    assert p.v().counts["bad_frame"] == 1 and p.v().counts["bad_value"] == 1


def test_global_setpoint_frames() -> None:
    p = Pipe()
    airborne(p)
    p.run(0.2, p.stream(0.0, 0.0, -2.5))
    assert p.result(176, 129, 6, 0) == ACCEPTED
    lat, lon = ne_to_latlon(3.0, -4.0, p.e.arrays.origin)
    for frame, alt, up in ((6, 6.0, 6.0), (5, 488.0 + 8.0, 8.0), (11, 3.0, 3.0)):
        def each(frame=frame, alt=alt) -> None:
            p.send(mavlink.MAVLink_set_position_target_global_int_message(
                0, 1, 1, frame, 0x9F8, int(round(lat * 1e7)), int(round(lon * 1e7)), alt,
                0, 0, 0, 0, 0, 0, 0, 0))
        p.run(4.0, each)
        assert p.pos() == pytest.approx([3.0, -4.0, up], abs=0.02)


def test_datalink_loss_action_is_optional() -> None:
    p = Pipe(datalink_loss_action=3)
    p.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    airborne(p)  # ~2.7 s
    p.run(6.0)
    assert p.v().mode == px4.HOLD  # COM_DL_LOSS_T = 10 s not reached
    p.run(3.0)
    assert p.v().mode == px4.LAND
    q = Pipe()  # default: off, as PX4 SITL
    q.send(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    airborne(q)
    q.run(15.0)
    assert q.v().mode == px4.HOLD


def script(p: Pipe) -> list[float]:
    """A fixed flight; returns every CHEM value published."""
    airborne(p)
    p.run(0.3, p.stream(30.0, 40.0, -5.0))
    p.result(176, 129, 6, 0)
    p.run(15.0, p.stream(30.0, 40.0, -5.0))
    return [m.value for _, m in p.log if m.get_type() == "NAMED_VALUE_FLOAT"]


def test_determinism_same_seed_same_readings_and_positions() -> None:
    kw = dict(count=2, seed=11, gps_noise_m=0.5, sigma_m=2.0)
    a, b, c = Pipe(**kw), Pipe(**kw), Pipe(**{**kw, "seed": 12})
    ra, rb, rc = script(a), script(b), script(c)
    assert len(ra) >= 16 and ra == rb and ra != rc
    assert np.array_equal(a.e.arrays.bodies.pos_m, b.e.arrays.bodies.pos_m)
    ga = [(m.lat, m.lon) for _, m in a.log if m.get_type() == "GLOBAL_POSITION_INT"]
    gb = [(m.lat, m.lon) for _, m in b.log if m.get_type() == "GLOBAL_POSITION_INT"]
    assert ga == gb


def test_published_readings_invert_to_d_plus_own_noise() -> None:
    sigma, seed = 3.0, 5
    p = Pipe(count=3, seed=seed, sigma_m=sigma, spill_ne_m=(30.0, 40.0))
    out = p.run(10.0)
    for i in range(3):
        vals = [m.value for k, m in out if k == i and m.get_type() == "NAMED_VALUE_FLOAT"]
        twin = np.random.default_rng(np.random.SeedSequence(seed).spawn(3)[i].spawn(2)[0])
        e = twin.normal(0.0, sigma, len(vals))
        d = math.dist(p.e.arrays.bodies.pos_m[i, :2], (30.0, 40.0))
        assert np.allclose(distance_estimate(np.array(vals), p.e.cfg.plume), d + e, rtol=3e-7)


def test_signing_rejects_unsigned_and_bad_commands() -> None:
    key = bytes(range(32))
    p = Pipe(signing_key=key)
    assert p.cmd(400, 1) == []  # unsigned: ignored
    assert p.v().counts["rx_COMMAND_LONG"] == 0 and p.e.links[0].counts["unsigned"] == 1
    p.gcs.signing.secret_key = bytes(32)  # wrong key
    p.gcs.signing.sign_outgoing = True
    p.gcs.signing.timestamp = now = int((time.time() - 1420070400) * 100_000)
    assert p.cmd(400, 1) == []
    assert p.e.links[0].counts["bad_signature"] == 1
    p.gcs.signing.secret_key = key
    p.gcs.signing.timestamp = now + 100
    p.gcs.signing.allow_unsigned_callback = lambda _m, _i: False
    out = p.cmd(400, 1)
    assert out[0].result == ACCEPTED and out[0].get_signed()
    assert p.v().armed
    assert all(m.get_signed() for _, m in p.run(1.1))


def test_mavproxy_style_sequence() -> None:
    """MAVProxy sends zeros, not NaN; `takeoff 5` is relative; `position` uses BODY_NED."""
    p = Pipe()
    assert p.result(400, 1, 0, 0, 0, 0, 0, 0) == ACCEPTED  # arm throttle
    assert p.result(22, 0, 0, 0, 0, 0, 0, 5.0) == ACCEPTED  # takeoff 5
    p.run(3.0)
    assert p.pos() == pytest.approx([0.0, 0.0, 2.5], abs=0.05)  # MIS_TAKEOFF_ALT, in place
    p.sp(1.0, 2.0, -3.0, frame=8, mask=3576)  # `position 1 2 3`: one BODY_NED setpoint
    assert p.result(176, 1, 6, 0) == ACCEPTED  # `long DO_SET_MODE 1 6 0`
    out = p.run(1.5)
    assert p.v().mode == px4.HOLD  # a single setpoint cannot hold offboard
    assert any(m.get_type() == "STATUSTEXT" and "offboard" in m.text for _, m in out)
    assert p.pos() == pytest.approx([0.0, 0.0, 2.5], abs=0.05)  # BODY_NED position ignored
    assert p.result(176, 1, 4, 6) == ACCEPTED  # `long DO_SET_MODE 1 4 6` = LAND
    assert p.v().mode == px4.LAND


def test_vehicle_state_machine_directly() -> None:
    """The bare state machine: decoded message + now in, replies out, tick for timers."""
    from sim_backend.engine import build_arrays
    from sim_backend.vehicle import Vehicle

    a = build_arrays(FleetConfig(count=2, sysids=[5, 6]))
    v = Vehicle(1, a)
    arm = mavlink.MAVLink_command_long_message(6, 1, 400, 0, 1, *[NAN] * 6)
    gcs = mavlink.MAVLink(None, 245, 190)
    arm = gcs.decode(bytearray(arm.pack(gcs)))
    [ack] = v.handle(arm, now_s=1.0)
    assert ack.get_type() == "COMMAND_ACK" and ack.result == ACCEPTED and v.armed
    assert a.base_mode[1] == 129 and a.base_mode[0] == 1
    to = gcs.decode(bytearray(mavlink.MAVLink_command_long_message(
        6, 1, 22, 0, *[NAN] * 7).pack(gcs)))
    assert v.handle(to, now_s=1.0)[0].result == ACCEPTED
    assert a.custom_mode[1] == px4.custom_mode(*px4.TAKEOFF)
    a.bodies.pos_m[1, 2] = 2.5  # as if the kinematics had climbed
    assert [m.text for m in v.tick(now_s=3.0)] == ["Takeoff detected"]
    assert v.mode == px4.HOLD
    assert v.tick(now_s=3.02) == [] and v.wake_s == math.inf  # idle: no more ticks needed


_INT_RANGES = {"uint8_t": (0, 255), "int8_t": (-128, 127), "uint16_t": (0, 65535),
               "int16_t": (-32768, 32767), "uint32_t": (0, 2**32 - 1),
               "int32_t": (-(2**31), 2**31 - 1), "uint64_t": (0, 2**63),
               "int64_t": (-(2**63), 2**63 - 1)}
_FLOATS = (0.0, 1.0, -1.0, NAN, math.inf, -math.inf, 1e30, -1e30, 3.0, 6.0, 21196.0, 1e-9)


def _random_value(rng: np.random.Generator, ftype: str, length: int):
    if ftype == "char":
        return bytes(rng.integers(0, 256, int(rng.integers(0, length + 1)), dtype=np.uint8))
    if ftype in ("float", "double"):
        one = lambda: float(_FLOATS[int(rng.integers(len(_FLOATS)))])  # noqa: E731
    else:
        lo, hi = _INT_RANGES[ftype]
        edge = (lo, hi, 0, 1, 2, 6)
        one = lambda: int(edge[int(rng.integers(6))]) if rng.random() < 0.5 else int(  # noqa: E731
            rng.integers(lo, hi, endpoint=True, dtype=np.int64 if lo < 0 else np.uint64))
    return [one() for _ in range(length)] if length else one()


def test_random_decoded_messages_never_raise_and_state_stays_finite() -> None:
    """Property: well-framed messages with hostile field values (NaN, inf, extremes)."""
    rng = np.random.default_rng(99)
    p = Pipe(count=1)
    airborne(p)
    classes = [mavlink.MAVLink_command_long_message, mavlink.MAVLink_command_int_message,
               mavlink.MAVLink_set_position_target_local_ned_message,
               mavlink.MAVLink_set_position_target_global_int_message,
               mavlink.MAVLink_param_set_message, mavlink.MAVLink_param_request_read_message,
               mavlink.MAVLink_mission_count_message,
               mavlink.MAVLink_file_transfer_protocol_message,
               mavlink.MAVLink_timesync_message, mavlink.MAVLink_heartbeat_message,
               mavlink.MAVLink_set_mode_message, mavlink.MAVLink_mission_request_list_message]
    commands = [400, 22, 21, 20, 176, 192, 511, 512, 520, 410, 31000]
    for k in range(4000):
        cls = classes[k % len(classes)]
        lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
        kw = {f: _random_value(rng, t, lengths[f])
              for f, t in zip(cls.fieldnames, cls.fieldtypes, strict=True)}
        if "target_system" in kw and rng.random() < 0.8:
            kw["target_system"] = 1
        if "command" in kw:
            kw["command"] = commands[int(rng.integers(len(commands)))]
        p.send(cls(**kw))
        if k % 20 == 0:
            p.run(0.1)
    v = p.v()
    assert v.counts["handler_error"] == 0
    assert np.all(np.isfinite(p.e.arrays.bodies.pos_m))
    assert np.all(np.isfinite(p.e.arrays.bodies.target_m))
    assert v.counts["bad_value"] > 0 and v.counts["rx_COMMAND_LONG"] > 300


def test_a_round_jump_sends_every_stream_it_waited_for_despite_rounding() -> None:
    """A coupled round's jump lasts until every vehicle's position and sensor streams fell
    due (`round_until_s`); a due time summed from intervals can sit a rounding error past
    the tick the jump stops at (seen: 92.32 + 0.2 against 4626 ticks of 0.02 s). That
    stream must still go out in the jump, or the round's report never comes (the main job's
    round 0 waited 5 s for a re-ask)."""
    p = Pipe(count=3, lockstep=True, coupled=True)
    e = p.e
    a = e.arrays
    e.advance(0.0, 0.0, e.round_until_s())  # publish the initial state once
    cols = [a.stream_col[m] for m in (33, 251)]
    for i in range(3):  # due 10-12 ticks on, each a hair late
        a.next_due_s[i, cols] = e.now_s + (10 + i) * e.dt_s + 1e-12
    until = e.round_until_s()
    sent = p.decode([g for _, g in e.advance(0.0, 0.0, until)])
    assert abs(e.now_s - until) < 1e-9
    got = {(m.get_srcSystem(), m.get_type()) for m in sent}
    for i in range(3):
        sysid = int(a.sysid[i])
        assert (sysid, "GLOBAL_POSITION_INT") in got and (sysid, "NAMED_VALUE_FLOAT") in got
    assert (a.next_due_s[:, cols] > e.now_s).all()  # every one of them went out
