"""Unit tests of the emulator's pure parts: geo, kinematics, sensor, codec, PX4 tables, config."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from mavswarm import geodesy as geo
from mavswarm.core.plume import Plume, concentration
from mavswarm.mavlink_codec import BatchEncoder, Codec, crc16_rows
from sim_backend import px4, sensor
from sim_backend.config import FleetConfig
from sim_backend.kinematics import Bodies, step

ORIGIN = (47.397742, 8.545594, 488.0)


# ----- geo -------------------------------------------------------------------------------------
def test_geo_round_trip_and_vectorised() -> None:
    rng = np.random.default_rng(1)
    ne = rng.uniform(-5000, 5000, (1000, 2))
    lat, lon = geo.ne_to_latlon(ne[:, 0], ne[:, 1], ORIGIN)
    n, e = geo.latlon_to_ne(lat, lon, ORIGIN)
    assert lat.shape == (1000,)
    assert np.max(np.abs(np.c_[n, e] - ne)) < 1e-6
    assert geo.latlon_to_ne(ORIGIN[0], ORIGIN[1], ORIGIN) == (0.0, 0.0)


def test_geo_scale_and_directions() -> None:
    lat, lon = geo.ne_to_latlon(1000.0, 0.0, ORIGIN)
    assert lat > ORIGIN[0] and lon == pytest.approx(ORIGIN[1])
    assert (lat - ORIGIN[0]) * math.pi / 180 * geo.EARTH_RADIUS_M == pytest.approx(1000, rel=1e-6)
    lat, lon = geo.ne_to_latlon(0.0, 1000.0, ORIGIN)
    assert lon > ORIGIN[1]
    n, e, u = geo.geodetic_to_neu(lat, lon, 500.0, ORIGIN)
    assert (float(n), float(e), float(u)) == pytest.approx((0.0, 1000.0, 12.0), abs=1e-6)
    lat2, lon2, alt2 = geo.neu_to_geodetic(n, e, u, geo.Origin(*ORIGIN))
    assert (float(lat2), float(lon2), float(alt2)) == pytest.approx((lat, lon, 500.0))


def test_geo_small_offsets_are_exact() -> None:
    lat, lon = geo.ne_to_latlon(0.01, -0.02, ORIGIN)
    n, e = geo.latlon_to_ne(lat, lon, ORIGIN)
    assert (float(n), float(e)) == pytest.approx((0.01, -0.02), abs=1e-9)


def test_geo_origin_validation() -> None:
    with pytest.raises(ValueError, match="lat_deg"):
        geo.Origin(91.0, 0.0, 0.0)


# ----- kinematics ------------------------------------------------------------------------------
def test_kinematics_speed_limits_and_arrival() -> None:
    b = Bodies(np.zeros((3, 3)))
    b.armed[:] = True
    b.target_m[:] = [[100.0, 0.0, 10.0], [0.0, 3.0, 0.0], [0.0, 0.0, 0.0]]
    b.armed[2] = False
    dt = 0.02
    for _ in range(50):
        step(b, dt)
        hs = np.hypot(b.vel_m_s[:, 0], b.vel_m_s[:, 1])
        assert np.all(hs <= b.h_speed_m_s + 1e-9)
        assert np.all(b.vel_m_s[:, 2] <= b.up_speed_m_s + 1e-9)
    assert b.pos_m[0, 0] == pytest.approx(5.0)  # 1 s at 5 m/s
    assert b.pos_m[0, 2] == pytest.approx(3.0)  # 1 s at 3 m/s up
    assert b.pos_m[1] == pytest.approx([0.0, 3.0, 0.0])  # arrived, stopped exactly
    assert np.all(b.pos_m[2] == 0.0)  # disarmed on the ground: no motion


def test_kinematics_disarmed_falls_and_velocity_mode() -> None:
    b = Bodies(np.array([[0.0, 0.0, 10.0], [0.0, 0.0, 5.0]]))
    b.ground_m[:] = 0.0
    b.armed[1] = True
    b.use_vel[1] = True
    b.vel_cmd_m_s[1] = [20.0, 0.0, 0.0]
    for _ in range(100):
        step(b, 0.02)
    assert b.pos_m[0, 2] == 0.0
    assert b.pos_m[1, 0] == pytest.approx(10.0)  # clipped to 5 m/s for 2 s


# ----- sensor ----------------------------------------------------------------------------------
def test_sensor_inversion_is_exactly_d_plus_noise() -> None:
    plume = Plume()
    rng, twin = np.random.default_rng(7), np.random.default_rng(7)
    d = np.linspace(5.0, 800.0, 500)
    r = np.array([sensor.read(x, 2.0, rng, plume) for x in d])
    e = twin.normal(0.0, 2.0, 500)
    assert np.allclose(sensor.distance_estimate(r, plume), d + e, rtol=1e-12)
    r32 = r.astype(np.float32)  # the MAVLink field is float32
    assert np.allclose(sensor.distance_estimate(r32, plume), d + e, rtol=2e-7)


def test_sensor_noise_statistics() -> None:
    """d_hat - d ~ N(0, sigma^2): mean within 4 standard errors, std within 3 %, fixed seed."""
    plume, sigma, n = Plume(), 1.5, 20000
    rngs = [np.random.default_rng(s) for s in range(n)]
    d = np.full(n, 120.0)
    err = sensor.distance_estimate(sensor.read_many(d, sigma, rngs, plume), plume) - d
    assert abs(err.mean()) < 4 * sigma / math.sqrt(n)
    assert err.std() == pytest.approx(sigma, rel=0.03)


def test_sensor_floor_and_zero_sigma() -> None:
    plume = Plume(floor_m=0.5)
    rng = np.random.default_rng(0)
    assert sensor.read(0.0, 0.0, rng, plume) == pytest.approx(float(concentration(0.5, plume)))
    assert sensor.read(42.0, 0.0, rng, plume) == pytest.approx(float(concentration(42.0, plume)))
    assert np.isinf(sensor.distance_estimate(0.0, plume))


# ----- wire (mavswarm.mavlink_codec, shared with the twin) ---------------------------------
@pytest.mark.parametrize("cls,kw", [
    (mavlink.MAVLink_heartbeat_message, dict(type=2, autopilot=12, base_mode=129,
                                             custom_mode=393216, system_status=4,
                                             mavlink_version=3)),
    (mavlink.MAVLink_heartbeat_message, dict(type=0, autopilot=0, base_mode=0, custom_mode=0,
                                             system_status=0, mavlink_version=0)),
    (mavlink.MAVLink_global_position_int_message, dict(time_boot_ms=99, lat=-473977420,
                                                       lon=85455940, alt=488000,
                                                       relative_alt=-5, vx=1, vy=-3, vz=0,
                                                       hdg=35999)),
    (mavlink.MAVLink_named_value_float_message, dict(time_boot_ms=5, name=b"CHEM", value=0.25)),
    (mavlink.MAVLink_home_position_message, dict(latitude=1, longitude=2, altitude=3, x=0.5,
                                                 y=0.0, z=0.0, q=[1.0, 0, 0, 0],
                                                 approach_x=0.0, approach_y=0.0,
                                                 approach_z=0.0, time_usec=7)),
])
def test_batch_encoder_matches_pymavlink(cls, kw) -> None:
    mav = mavlink.MAVLink(None, srcSystem=9, srcComponent=1)
    mav.seq = 200
    ref = cls(**kw).pack(mav)
    enc = BatchEncoder(cls)
    vals = {k: np.array([v, v]) for k, v in kw.items()}
    frames = enc.encode(vals, np.array([9, 9]), np.array([200, 200]))
    assert frames == [ref, ref]


def test_numpy_crc_matches_pymavlink() -> None:
    rng = np.random.default_rng(3)
    data = rng.integers(0, 256, (50, 40)).astype(np.uint8)
    lengths = rng.integers(1, 41, 50)
    crc = crc16_rows(data, lengths)
    for r in range(50):
        assert crc[r] == mavlink.x25crc(bytes(data[r, : lengths[r]])).crc


def test_link_classifies_bad_input() -> None:
    link = Codec(1)
    gcs = mavlink.MAVLink(None, 245, 190)
    good = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(gcs)
    bad_crc = good[:-1] + bytes([good[-1] ^ 0xFF])
    unknown = bytes([253, 1, 0, 0, 0, 245, 190, 0x39, 0x30, 0, 7, 0, 0])
    assert len(link.parse(good)) == 1
    assert link.parse(b"hello world") == []
    assert link.parse(bad_crc) == []
    assert link.parse(unknown) == []
    assert link.parse(good[:8]) == []
    c = link.counts
    assert (c["rx_messages"], c["not_mavlink"], c["bad_crc"], c["unknown_msgid"],
            c["truncated"]) == (1, 1, 1, 1, 1)
    assert len(link.parse(good + good)) == 2  # two frames in one datagram


# ----- PX4 tables ------------------------------------------------------------------------------
def test_px4_mode_numbers() -> None:
    assert px4.custom_mode(*px4.OFFBOARD) == 393216
    assert px4.custom_mode(*px4.HOLD) == 50593792
    assert px4.custom_mode(*px4.TAKEOFF) == 33816576
    assert px4.custom_mode(*px4.LAND) == 100925440
    assert px4.custom_mode(*px4.RTL) == 84148224
    assert px4.custom_mode(*px4.POSCTL) == 196608
    assert px4.split_custom_mode(100925440) == (4, 6)
    assert px4.mode_name(4, 9) == "UNKNOWN"


def test_px4_bytewise_int_params() -> None:
    wire = px4.encode_param(5, px4.PARAM_INT32)
    assert px4.decode_param(wire, px4.PARAM_INT32) == 5.0
    assert px4.encode_param(2.5, px4.PARAM_REAL32) == 2.5
    names = {p.name for p in px4.PARAM_SPECS}
    assert {"MIS_TAKEOFF_ALT", "MPC_XY_CRUISE", "MPC_Z_VEL_MAX_UP", "COM_OF_LOSS_T",
            "NAV_DLL_ACT", "MAV_SYS_ID"} <= names


# ----- config ----------------------------------------------------------------------------------
@pytest.mark.parametrize("kw,field", [
    (dict(count=0), "count"), (dict(speed_factor=0), "speed_factor"),
    (dict(origin=(100.0, 0.0, 0.0)), "origin"), (dict(count=2, sysids=[1]), "sysids"),
    (dict(count=41), "send_ports"), (dict(signing_key=b"short"), "signing_key"),
    (dict(stream_rates_hz={"NOPE": 1.0}), "stream_rates_hz"), (dict(layout="hex"), "layout"),
    (dict(count=2, homes_ne_m=[[0, 0]]), "homes_ne_m"), (dict(base_port=70000), "base_port"),
])
def test_config_errors_name_the_field(kw, field) -> None:
    with pytest.raises(ValueError, match=f"FleetConfig.{field}"):
        FleetConfig(**kw)


def test_config_layouts_and_ports() -> None:
    cfg = FleetConfig(count=5, spacing_m=10.0)
    assert cfg.listen() == [14580, 14581, 14582, 14583, 14584]
    assert cfg.sends() == [14540, 14541, 14542, 14543, 14544]
    assert cfg.homes().tolist() == [[0, 0], [0, 10], [0, 20], [10, 0], [10, 10]]
    assert cfg.sysid_list() == [1, 2, 3, 4, 5]
    r = FleetConfig(count=100, layout="random", area_m=(50.0, 20.0), listen_base_port=20000)
    h = r.homes()
    assert h.min() >= 0 and h[:, 0].max() <= 50 and h[:, 1].max() <= 20
    assert FleetConfig(count=300, listen_base_port=30000).sysid_list()[254] == 1
    assert FleetConfig(stream_rates_hz={"HEARTBEAT": 2.0, 33: 0}).rates_hz()[0] == 2.0


def test_geo_scalar_form_matches_vectorised() -> None:
    rng = np.random.default_rng(5)
    o = geo.Origin(*ORIGIN)
    for n, e in rng.uniform(-3000, 3000, (200, 2)):
        lat, lon = geo.ne_to_latlon(n, e, o)
        assert geo.latlon_to_ne_scalar(float(lat), float(lon), o) == pytest.approx(
            (n, e), abs=1e-6)
    assert geo.latlon_to_ne_scalar(o.lat_deg, o.lon_deg, o) == (0.0, 0.0)
