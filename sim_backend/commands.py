"""COMMAND_LONG / COMMAND_INT handling for `vehicle.Vehicle`, each answered with a COMMAND_ACK.

Supported: COMPONENT_ARM_DISARM (400), NAV_TAKEOFF (22; NaN params -> MIS_TAKEOFF_ALT above
ground; a param7 at or below home altitude, as MAVProxy's relative `takeoff 5`, also uses
MIS_TAKEOFF_ALT; a COMMAND_INT's z is read in its frame, AMSL or relative to home/ground),
NAV_LAND (21), NAV_RETURN_TO_LAUNCH (20), DO_SET_MODE (176; param1 needs the custom flag, the
armed bit is ignored; param2 main, param3 sub), DO_REPOSITION (192; HOLD at lat/lon/alt, NaN
keeps the current value), REQUEST_MESSAGE (512), SET_MESSAGE_INTERVAL (511),
REQUEST_AUTOPILOT_CAPABILITIES (520), GET_HOME_POSITION (410). Anything else: UNSUPPORTED.
Every handler is idempotent: a resend of the same command leaves the state as the first did.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from mavswarm.geodesy import latlon_to_ne
from sim_backend import px4, streams

if TYPE_CHECKING:
    from sim_backend.vehicle import Vehicle

Msg = mavlink.MAVLink_message

INT32_MAX = 2**31 - 1
_RELATIVE_FRAMES = (3, 6, 10, 11)  # GLOBAL_RELATIVE_ALT(_INT), GLOBAL_TERRAIN_ALT(_INT)


def _latlon_set(lat: float, lon: float) -> bool:
    """True for a usable lat/lon pair: on the globe (a NaN cast to int32 by a client is not)
    and not MAVProxy's 0, 0 filler."""
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):  # also False for NaN
        return False
    return not (lat == 0.0 and lon == 0.0)


def _params(msg: Msg) -> tuple[list[float], int]:
    """(p1..p7, frame) of a COMMAND_LONG or COMMAND_INT (x/y as degrees, unset -> NaN)."""
    p = [float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4)]
    if msg.get_type() == "COMMAND_INT":
        x, y = int(msg.x), int(msg.y)
        unset = x == INT32_MAX or (x == 0 and y == 0)
        p += [math.nan if unset else x * 1e-7, math.nan if unset else y * 1e-7, float(msg.z)]
        return p, int(msg.frame)
    return p + [float(msg.param5), float(msg.param6), float(msg.param7)], 0


def ack(v: Vehicle, msg: Msg, result: int) -> Msg:
    """COMMAND_ACK for `msg`, addressed to its sender."""
    return mavlink.MAVLink_command_ack_message(
        msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())


def enter(v: Vehicle, mode: tuple[int, int]) -> None:
    """Switch to an auto mode with PX4's targets (HOLD here, LAND below, RTL home)."""
    if mode == v.mode:
        return
    b, i = v.a.bodies, v.i
    if mode == px4.LAND:
        v.set_mode(px4.LAND, px4.LANDED_LANDING)
        v.set_target(np.array([*b.pos_m[i, :2], b.ground_m[i] - 1.0]))
    elif mode == px4.RTL:
        v.set_mode(px4.RTL, 0)
        up = max(b.pos_m[i, 2], b.ground_m[i] + v.params["RTL_RETURN_ALT"])
        v.set_target(np.array([*b.pos_m[i, :2], up]))
    else:
        v.set_mode(mode)
        v.hold_here()


def _arm(v, msg, p, now_s, loss) -> int:
    force = p[1] == px4.FORCE_MAGIC
    if p[0] == 1.0:
        if v.armed:
            return px4.RESULT_ACCEPTED
        if v.mode == px4.OFFBOARD and not v.offboard_available(loss) and not force:
            return px4.RESULT_DENIED
        v.set_armed(True)
        return px4.RESULT_ACCEPTED
    if p[0] == 0.0:
        if v.armed and v.height_m > 0.3 and not force:
            return px4.RESULT_DENIED
        if v.armed:
            v.set_armed(False)
        return px4.RESULT_ACCEPTED
    v.counts["bad_value"] += 1
    return px4.RESULT_DENIED


def takeoff(v: Vehicle, p7_amsl: float = math.nan, lat: float = math.nan,
            lon: float = math.nan) -> int:
    """Enter AUTO.TAKEOFF toward MIS_TAKEOFF_ALT (or an AMSL p7 above home) over lat/lon."""
    if not v.armed:
        return px4.RESULT_DENIED
    b, i = v.a.bodies, v.i
    ground = float(b.ground_m[i])
    up = ground + v.params["MIS_TAKEOFF_ALT"]
    if math.isfinite(p7_amsl) and p7_amsl - v.a.origin.alt_m > float(v.a.home_m[i, 2]) + 0.5:
        up = p7_amsl - v.a.origin.alt_m
    ne = b.pos_m[i, :2].copy() if v.mode != px4.TAKEOFF else b.target_m[i, :2].copy()
    if _latlon_set(lat, lon):
        n, e = latlon_to_ne(lat, lon, v.a.origin)
        ne = np.array([float(n), float(e)])
    if v.mode != px4.TAKEOFF:
        v.set_mode(px4.TAKEOFF, px4.LANDED_TAKEOFF)
    v.set_target(np.array([ne[0], ne[1], up]))
    return px4.RESULT_ACCEPTED


def land(v: Vehicle) -> int:
    """AUTO.LAND where it is (a disarmed vehicle on the ground: nothing to do)."""
    if v.armed or v.height_m >= 0.3:
        enter(v, px4.LAND)
    return px4.RESULT_ACCEPTED


def rtl(v: Vehicle) -> int:
    """AUTO.RTL: climb to RTL_RETURN_ALT, fly home, land."""
    if not v.armed:
        return px4.RESULT_DENIED
    enter(v, px4.RTL)
    return px4.RESULT_ACCEPTED


def _land(v, msg, p, now_s, loss) -> int:
    return land(v)


def _rtl(v, msg, p, now_s, loss) -> int:
    return rtl(v)


def set_mode(v: Vehicle, base: float, main: float, sub: float, loss: float) -> int:
    """DO_SET_MODE semantics: the PX4 mode (main, sub) if allowed now."""
    if not (math.isfinite(base) and math.isfinite(main) and math.isfinite(sub)):
        v.counts["bad_value"] += 1
        return px4.RESULT_DENIED
    if not int(base) & px4.FLAG_CUSTOM:
        return px4.RESULT_DENIED
    mode = (int(main), int(sub) if int(main) == px4.MAIN_AUTO else 0)
    if mode == v.mode:
        return px4.RESULT_ACCEPTED
    if mode == px4.OFFBOARD:
        if not v.offboard_available(loss):
            return px4.RESULT_TEMP_REJECTED
        v.set_mode(px4.OFFBOARD)
        v.apply_setpoint()
        return px4.RESULT_ACCEPTED
    if mode == px4.TAKEOFF:
        return takeoff(v)
    if mode == px4.LAND:
        return land(v)
    if mode == px4.RTL:
        return rtl(v)
    if mode in (px4.HOLD, px4.POSCTL):
        enter(v, mode)
        return px4.RESULT_ACCEPTED
    return px4.RESULT_DENIED


def _do_set_mode(v, msg, p, now_s, loss) -> int:
    return set_mode(v, p[0], p[1], p[2], loss)


def _takeoff(v, msg, p, now_s, loss) -> int:
    alt, frame = p[6], int(getattr(msg, "frame", 0))
    if frame in _RELATIVE_FRAMES and math.isfinite(alt):  # COMMAND_INT: z in its frame
        alt = v.a.origin.alt_m + v.alt_to_up(alt, frame)
    return takeoff(v, alt, p[4], p[5])


def _reposition(v, msg, p, now_s, loss, frame: int = 0) -> int:
    if not v.armed:
        return px4.RESULT_DENIED
    b, i = v.a.bodies, v.i
    target = b.pos_m[i].copy()
    if _latlon_set(p[4], p[5]):
        n, e = latlon_to_ne(p[4], p[5], v.a.origin)
        target[:2] = float(n), float(e)
    if math.isfinite(p[6]):
        target[2] = v.alt_to_up(p[6], frame)
    if v.mode != px4.HOLD:
        v.set_mode(px4.HOLD)
    v.set_target(target)
    if math.isfinite(p[3]):
        b.yaw_rad[i] = math.radians(p[3])
    return px4.RESULT_ACCEPTED


def _interval(v, msg, p, now_s, loss) -> int:
    msg_id, us = p[0], p[1]
    if not (math.isfinite(msg_id) and math.isfinite(us)):
        v.counts["bad_value"] += 1
        return px4.RESULT_DENIED
    msg_id = int(msg_id)
    if us < 0:
        interval = math.inf
    elif us == 0:
        rate = streams.DEFAULT_RATES_HZ.get(msg_id, 0.0)
        col = v.a.stream_col.get(msg_id)
        rate = 1.0 / v.a.default_interval_s[col] if col is not None else rate
        interval = 1.0 / rate if rate > 0 else math.inf
    else:
        interval = us * 1e-6
    return px4.RESULT_ACCEPTED if v.a.set_interval(v.i, msg_id, interval, now_s) \
        else px4.RESULT_DENIED


def _request_reply(v, msg_id: int, now_s: float) -> tuple[int, list]:
    if msg_id not in streams.STREAMS:
        return px4.RESULT_UNSUPPORTED, []
    if msg_id == 251 and not v.a.sensor_ok[v.i]:
        return px4.RESULT_FAILED, []
    return px4.RESULT_ACCEPTED, [streams.one_message(v.a, msg_id, v.i, now_s)]


HANDLERS = {
    400: _arm, 22: _takeoff, 21: _land, 20: _rtl, 176: _do_set_mode, 511: _interval,
}
REQUESTS = {512: None, 520: 148, 410: 242}


def handle(v: Vehicle, msg: Msg, now_s: float, loss: float) -> list[Msg]:
    """Execute one command addressed to `v`; returns [COMMAND_ACK, optional reply messages]."""
    p, frame = _params(msg)
    cmd = int(msg.command)
    v.counts["commands"] += 1
    if cmd in REQUESTS:
        msg_id = REQUESTS[cmd]
        if msg_id is None:
            msg_id = int(p[0]) if math.isfinite(p[0]) else -1
        result, extra = _request_reply(v, msg_id, now_s)
        return [ack(v, msg, result), *extra]
    if cmd == 192:
        return [ack(v, msg, _reposition(v, msg, p, now_s, loss, frame))]
    handler = HANDLERS.get(cmd)
    if handler is None:
        v.counts["unsupported_command"] += 1
        return [ack(v, msg, px4.RESULT_UNSUPPORTED)]
    return [ack(v, msg, handler(v, msg, p, now_s, loss))]
