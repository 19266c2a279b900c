"""Every telemetry stream: rate control, one-shot requests, frames, GPS noise (in-memory)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from mavswarm.geodesy import Origin, latlon_to_ne
from sim_backend import px4, streams
from tests.test_emulator_vehicle import ACCEPTED, Pipe, airborne

NAMES = {mid: cls.msgname for mid, (cls, _) in streams.STREAMS.items()}


@pytest.mark.parametrize("mid", sorted(streams.STREAMS))
def test_each_stream_rate_off_default_and_one_shot(mid: int) -> None:
    p = Pipe()
    airborne(p)  # POSITION_TARGET_* only go out while armed
    kind = NAMES[mid]
    assert p.result(511, mid, 200_000) == ACCEPTED  # 5 Hz
    n = sum(m.get_type() == kind for _, m in p.run(2.0))
    assert 9 <= n <= 11, (kind, n)
    assert p.result(511, mid, -1) == ACCEPTED
    assert not any(m.get_type() == kind for _, m in p.run(1.5))
    out = p.cmd(512, mid)
    assert [m.get_type() for m in out] == ["COMMAND_ACK", kind]
    assert out[0].result == ACCEPTED and out[1].get_srcComponent() == 1
    assert p.result(511, mid, 0) == ACCEPTED  # back to the default rate
    default = streams.DEFAULT_RATES_HZ[mid]
    n = sum(m.get_type() == kind for _, m in p.run(4.0))
    assert abs(n - default * 4.0) <= 1.0, (kind, n)


def test_local_position_is_relative_to_each_vehicles_own_origin() -> None:
    p = Pipe(count=2, homes_ne_m=[[0.0, 0.0], [30.0, -20.0]])
    out = p.run(2.5)
    for i in (0, 1):
        lp = [m for j, m in out if j == i and m.get_type() == "LOCAL_POSITION_NED"][-1]
        assert (lp.x, lp.y, lp.z) == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)
        home = [m for j, m in out if j == i and m.get_type() == "HOME_POSITION"][-1]
        assert (home.x, home.y, home.z) == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)
    gpi = [m for j, m in out if j == 1 and m.get_type() == "GLOBAL_POSITION_INT"][-1]
    n, e = latlon_to_ne(gpi.lat * 1e-7, gpi.lon * 1e-7, Origin(*p.e.cfg.origin))
    assert (float(n), float(e)) == pytest.approx((30.0, -20.0), abs=0.02)
    p.sp(4.0, 3.0, -5.0, i=1)  # a local setpoint is in vehicle 1's own frame
    assert p.result(176, 1, 6, 0, i=1) == ACCEPTED
    assert p.result(400, 1, i=1) == ACCEPTED
    p.run(4.0, lambda: p.sp(4.0, 3.0, -5.0, i=1))
    assert p.pos(1) == pytest.approx([34.0, -17.0, 5.0], abs=0.01)
    lp = p.last("LOCAL_POSITION_NED", [(j, m) for j, m in p.log if j == 1])
    assert (lp.x, lp.y, lp.z) == pytest.approx((4.0, 3.0, -5.0), abs=0.01)


@pytest.mark.parametrize("noise", [0.0, 0.5])
def test_gps_noise_on_reported_positions_only(noise: float) -> None:
    p = Pipe(gps_noise_m=noise, seed=3)
    out = p.run(20.0)
    o = Origin(*p.e.cfg.origin)
    gpi = [m for _, m in out if m.get_type() == "GLOBAL_POSITION_INT"]
    ne = np.array([[float(x) for x in latlon_to_ne(m.lat * 1e-7, m.lon * 1e-7, o)] for m in gpi])
    lp = np.array([[m.x, m.y, m.z] for _, m in out if m.get_type() == "LOCAL_POSITION_NED"])
    assert len(gpi) >= 190 and np.all(p.pos() == 0.0)  # the true position does not move
    if noise == 0.0:
        assert np.abs(ne).max() < 0.01 and np.abs(lp).max() == 0.0
    else:
        assert np.std(ne[:, 0]) == pytest.approx(noise, rel=0.25)
        assert np.std(lp[:, 2]) == pytest.approx(noise, rel=0.25)
    assert p.last("HOME_POSITION", out).altitude == 488000  # home is not noisy


def test_landed_states_through_a_flight() -> None:
    p = Pipe()
    seen = []

    def record(out: list) -> None:
        for _, m in out:
            if m.get_type() == "EXTENDED_SYS_STATE" and (not seen or seen[-1] != m.landed_state):
                seen.append(m.landed_state)
    record(p.run(1.1))
    airborne(p)
    record(p.log)
    assert p.result(21) == ACCEPTED
    record(p.run(6.0))
    assert seen == [px4.LANDED_ON_GROUND, px4.LANDED_TAKEOFF, px4.LANDED_IN_AIR,
                    px4.LANDED_LANDING, px4.LANDED_ON_GROUND]


def test_vfr_hud_speeds_heading_and_climb() -> None:
    p = Pipe(stream_rates_hz={"VFR_HUD": 4.0})
    airborne(p)

    def east(d: float = -2.5):
        return lambda: p.send(mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 1, 0x9F8, 0.0, 50.0, d, 0, 0, 0, 0, 0, 0, math.pi / 2, 0))
    p.run(0.3, east())
    assert p.result(176, 1, 6, 0) == ACCEPTED
    hud = p.last("VFR_HUD", p.run(3.0, east()))
    assert hud.groundspeed == pytest.approx(5.0, abs=0.01) and hud.heading == 90
    assert hud.alt == pytest.approx(488.0 + 2.5 + 0.0, abs=0.01) and hud.throttle == 50
    hud = p.last("VFR_HUD", p.run(1.0, east(-20.0)))  # climbing at MPC_Z_VEL_MAX_UP
    assert hud.climb == pytest.approx(3.0, abs=0.01)


def test_gps_battery_and_sys_status_fields() -> None:
    p = Pipe()
    out = p.run(2.1)
    gps = p.last("GPS_RAW_INT", out)
    assert gps.fix_type == 3 and gps.satellites_visible >= 6 and 0 < gps.eph < 200
    bat = p.last("BATTERY_STATUS", out)
    assert bat.voltages[0] > 0 and bat.battery_remaining == 100
    ss = p.last("SYS_STATUS", out)
    assert ss.voltage_battery > 0 and ss.battery_remaining == 100
    bits = 0x1 | 0x2 | 0x4 | 0x20 | 0x10000000  # gyro, accel, mag, GPS, pre-arm check
    for field in ("present", "enabled", "health"):
        assert getattr(ss, "onboard_control_sensors_" + field) & bits == bits
    airborne(p)
    p.run(120.0)  # the battery drains in flight, as PX4 SITL's, never below 50 %
    assert 80 <= p.last("SYS_STATUS").battery_remaining < 100
