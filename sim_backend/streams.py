"""Telemetry the vehicles publish: vectorised field builders, one per message type.

Each builder maps (arrays, rows idx, now_s) to {field: array} for the rows `idx`; the same
builders serve the periodic streams (batch-encoded by the fleet) and one-shot replies to
REQUEST_MESSAGE (`one_message`). Default rates (Hz, simulated time) are in `DEFAULT_RATES_HZ`;
clients change them per vehicle with SET_MESSAGE_INTERVAL.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from mavswarm.geodesy import neu_to_geodetic
from sim_backend import px4
from sim_backend.sensor import CHEM_NAME, horizontal_distance_m, read_many
from sim_backend.state import FleetArrays

Fields = dict[str, np.ndarray | int | float | bytes]

# msg id -> default rate in Hz (0 = only on request); NAMED_VALUE_FLOAT is the CHEM sensor
DEFAULT_RATES_HZ: dict[int, float] = {
    0: 1.0,  # HEARTBEAT
    1: 1.0,  # SYS_STATUS
    24: 1.0,  # GPS_RAW_INT
    30: 10.0,  # ATTITUDE
    32: 10.0,  # LOCAL_POSITION_NED
    33: 10.0,  # GLOBAL_POSITION_INT
    49: 0.0,  # GPS_GLOBAL_ORIGIN
    74: 0.0,  # VFR_HUD (speeds for QGroundControl's instruments; enable it with a rate)
    85: 2.0,  # POSITION_TARGET_LOCAL_NED (while armed)
    87: 2.0,  # POSITION_TARGET_GLOBAL_INT (while armed)
    147: 0.5,  # BATTERY_STATUS
    148: 0.0,  # AUTOPILOT_VERSION
    242: 0.5,  # HOME_POSITION
    245: 1.0,  # EXTENDED_SYS_STATE
    251: 1.0,  # NAMED_VALUE_FLOAT "CHEM" (sensor_rate_hz)
}


def _ms(now_s: float) -> int:
    return int(now_s * 1000.0) & 0xFFFFFFFF


def _geo(a: FleetArrays, pos: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    lat, lon, alt = neu_to_geodetic(pos[:, 0], pos[:, 1], pos[:, 2], a.origin)
    return np.rint(lat * 1e7), np.rint(lon * 1e7), alt


def _reported(a: FleetArrays, idx: np.ndarray) -> np.ndarray:
    return a.bodies.pos_m[idx] + a.gps_err_m[idx]


def heartbeat(a: FleetArrays, idx: np.ndarray, now_s: float) -> Fields:
    return {"type": px4.MAV_TYPE_QUADROTOR, "autopilot": px4.MAV_AUTOPILOT_PX4,
            "base_mode": a.base_mode[idx], "custom_mode": a.custom_mode[idx],
            "system_status": a.system_status[idx], "mavlink_version": 3}


def _battery_pct(a: FleetArrays, idx: np.ndarray) -> np.ndarray:
    return np.clip(100.0 - a.flight_s[idx] / 12.0, 50.0, 100.0).astype(np.int8)


def sys_status(a: FleetArrays, idx: np.ndarray, now_s: float) -> Fields:
    bits = px4.SENSOR_BITS
    return {"onboard_control_sensors_present": bits, "onboard_control_sensors_enabled": bits,
            "onboard_control_sensors_health": bits, "load": 200, "voltage_battery": 16200,
            "current_battery": -1, "battery_remaining": _battery_pct(a, idx)}


def global_position_int(a: FleetArrays, idx: np.ndarray, now_s: float) -> Fields:
    pos = _reported(a, idx)
    lat, lon, alt = _geo(a, pos)
    v = a.bodies.vel_m_s[idx]
    hdg = np.rint(np.degrees(a.bodies.yaw_rad[idx]) * 100.0) % 36000
    return {"time_boot_ms": _ms(now_s), "lat": lat, "lon": lon, "alt": np.rint(alt * 1000.0),
            "relative_alt": np.rint((pos[:, 2] - a.home_m[idx, 2]) * 1000.0),
            "vx": np.rint(v[:, 0] * 100.0), "vy": np.rint(v[:, 1] * 100.0),
            "vz": np.rint(-v[:, 2] * 100.0), "hdg": hdg}


def local_position_ned(a: FleetArrays, idx: np.ndarray, now_s: float) -> Fields:
    d = _reported(a, idx) - a.local_origin_m[idx]
    v = a.bodies.vel_m_s[idx]
    return {"time_boot_ms": _ms(now_s), "x": d[:, 0], "y": d[:, 1], "z": -d[:, 2],
            "vx": v[:, 0], "vy": v[:, 1], "vz": -v[:, 2]}


def attitude(a: FleetArrays, idx: np.ndarray, now_s: float) -> Fields:
    yaw = (a.bodies.yaw_rad[idx] + np.pi) % (2 * np.pi) - np.pi
    return {"time_boot_ms": _ms(now_s), "yaw": yaw}


def extended_sys_state(a: FleetArrays, idx: np.ndarray, now_s: float) -> Fields:
    return {"vtol_state": 0, "landed_state": a.landed_state[idx]}


def home_position(a: FleetArrays, idx: np.ndarray, now_s: float) -> Fields:
    h = a.home_m[idx]
    lat, lon, alt = _geo(a, h)
    d = h - a.local_origin_m[idx]
    q = np.zeros((len(idx), 4))
    q[:, 0] = 1.0
    return {"latitude": lat, "longitude": lon, "altitude": np.rint(alt * 1000.0),
            "x": d[:, 0], "y": d[:, 1], "z": -d[:, 2], "q": q,
            "time_usec": int(now_s * 1e6)}


def gps_global_origin(a: FleetArrays, idx: np.ndarray, now_s: float) -> Fields:
    lat, lon, alt = _geo(a, a.local_origin_m[idx])
    return {"latitude": lat, "longitude": lon, "altitude": np.rint(alt * 1000.0),
            "time_usec": int(now_s * 1e6)}


def gps_raw_int(a: FleetArrays, idx: np.ndarray, now_s: float) -> Fields:
    lat, lon, alt = _geo(a, _reported(a, idx))
    v = a.bodies.vel_m_s[idx]
    cog = np.rint(np.degrees(np.arctan2(v[:, 1], v[:, 0])) * 100.0) % 36000
    return {"time_usec": int(now_s * 1e6), "fix_type": 3, "lat": lat, "lon": lon,
            "alt": np.rint(alt * 1000.0), "eph": 80, "epv": 120,
            "vel": np.rint(np.hypot(v[:, 0], v[:, 1]) * 100.0), "cog": cog,
            "satellites_visible": 14, "alt_ellipsoid": np.rint(alt * 1000.0)}


def battery_status(a: FleetArrays, idx: np.ndarray, now_s: float) -> Fields:
    volts = np.full((len(idx), 10), 65535, dtype=np.uint16)
    volts[:, 0] = 16200
    return {"id": 0, "battery_function": 1, "type": 1, "temperature": 32767,
            "voltages": volts, "current_battery": -1, "current_consumed": -1,
            "energy_consumed": -1, "battery_remaining": _battery_pct(a, idx), "charge_state": 1}


def autopilot_version(a: FleetArrays, idx: np.ndarray, now_s: float) -> Fields:
    return {"capabilities": px4.CAPABILITIES, "flight_sw_version": px4.FLIGHT_SW_VERSION,
            "uid": 0x4D53_0000_0000 + a.sysid[idx].astype(np.uint64)}


def vfr_hud(a: FleetArrays, idx: np.ndarray, now_s: float) -> Fields:
    v = a.bodies.vel_m_s[idx]
    ground = np.hypot(v[:, 0], v[:, 1])
    _, _, alt = _geo(a, _reported(a, idx))
    heading = np.rint(np.degrees(a.bodies.yaw_rad[idx])).astype(int) % 360
    return {"airspeed": ground, "groundspeed": ground, "heading": heading,
            "throttle": np.where(a.bodies.armed[idx], 50, 0), "alt": alt, "climb": v[:, 2]}


def _target_local(a: FleetArrays, idx: np.ndarray) -> np.ndarray:
    return a.bodies.target_m[idx] - a.local_origin_m[idx]


def position_target_local_ned(a: FleetArrays, idx: np.ndarray, now_s: float) -> Fields:
    d = _target_local(a, idx)
    vc = a.bodies.vel_cmd_m_s[idx]
    return {"time_boot_ms": _ms(now_s), "coordinate_frame": 1, "type_mask": a.sp_type_mask[idx],
            "x": d[:, 0], "y": d[:, 1], "z": -d[:, 2], "vx": vc[:, 0], "vy": vc[:, 1],
            "vz": -vc[:, 2], "yaw": a.bodies.yaw_rad[idx]}


def position_target_global_int(a: FleetArrays, idx: np.ndarray, now_s: float) -> Fields:
    lat, lon, alt = _geo(a, a.bodies.target_m[idx])
    vc = a.bodies.vel_cmd_m_s[idx]
    return {"time_boot_ms": _ms(now_s), "coordinate_frame": 5, "type_mask": a.sp_type_mask[idx],
            "lat_int": lat, "lon_int": lon, "alt": alt, "vx": vc[:, 0], "vy": vc[:, 1],
            "vz": -vc[:, 2], "yaw": a.bodies.yaw_rad[idx]}


def chem(a: FleetArrays, idx: np.ndarray, now_s: float) -> Fields:
    """CHEM reading: a fresh sample per publication, stamped with its (sim) time."""
    d = horizontal_distance_m(a.bodies.pos_m[idx], a.spill_ne_m)
    value = read_many(d, a.sigma_m, [a.sensor_rngs[i] for i in idx.tolist()], a.plume)
    return {"time_boot_ms": _ms(now_s), "name": CHEM_NAME.encode(), "value": value}


STREAMS: dict[int, tuple[type, Callable[[FleetArrays, np.ndarray, float], Fields]]] = {
    0: (mavlink.MAVLink_heartbeat_message, heartbeat),
    1: (mavlink.MAVLink_sys_status_message, sys_status),
    24: (mavlink.MAVLink_gps_raw_int_message, gps_raw_int),
    30: (mavlink.MAVLink_attitude_message, attitude),
    32: (mavlink.MAVLink_local_position_ned_message, local_position_ned),
    33: (mavlink.MAVLink_global_position_int_message, global_position_int),
    49: (mavlink.MAVLink_gps_global_origin_message, gps_global_origin),
    74: (mavlink.MAVLink_vfr_hud_message, vfr_hud),
    85: (mavlink.MAVLink_position_target_local_ned_message, position_target_local_ned),
    87: (mavlink.MAVLink_position_target_global_int_message, position_target_global_int),
    147: (mavlink.MAVLink_battery_status_message, battery_status),
    148: (mavlink.MAVLink_autopilot_version_message, autopilot_version),
    242: (mavlink.MAVLink_home_position_message, home_position),
    245: (mavlink.MAVLink_extended_sys_state_message, extended_sys_state),
    251: (mavlink.MAVLink_named_value_float_message, chem),
}
STREAM_IDS: tuple[int, ...] = tuple(STREAMS)
NEEDS_ARMED = frozenset({85, 87})


def eligible(a: FleetArrays, msg_id: int, idx: np.ndarray) -> np.ndarray:
    """Rows of `idx` that publish `msg_id` now (targets only while armed, CHEM only if ok)."""
    if msg_id in NEEDS_ARMED:
        return idx[a.bodies.armed[idx]]
    if msg_id == 251:
        return idx[a.sensor_ok[idx]]
    return idx


def one_message(a: FleetArrays, msg_id: int, i: int, now_s: float) -> mavlink.MAVLink_message:
    """Build the pymavlink message `msg_id` for vehicle i (for replies and signed links)."""
    cls, build = STREAMS[msg_id]
    values = build(a, np.array([i]), now_s)
    kwargs = {}
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        v = values.get(name, 0)
        arr = np.asarray(v)
        if arr.ndim and arr.shape[0] == 1 and not isinstance(v, bytes):
            arr = arr[0]
        if isinstance(v, bytes) or ftype == "char":
            kwargs[name] = v if isinstance(v, bytes) else b""
        elif arr.ndim:
            kwargs[name] = arr.tolist()
        else:
            kwargs[name] = float(arr) if ftype in ("float", "double") else int(arr)
    for k, length in zip(cls.ordered_fieldnames, cls.array_lengths, strict=True):
        if length and not isinstance(kwargs[k], (bytes, list)):
            kwargs[k] = [kwargs[k]] * length
    return cls(**kwargs)
