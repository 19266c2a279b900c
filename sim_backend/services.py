"""Non-command microservices of a vehicle: parameters, mission (empty), FTP (NAK), TIMESYNC,
and the legacy SET_MODE message.

- PARAM_REQUEST_LIST / PARAM_REQUEST_READ (by name, or by index when param_index >= 0) /
  PARAM_SET answer PARAM_VALUE. An unknown name or index is counted (`bad_param`) and not
  answered (as PX4); an out-of-range or non-finite PARAM_SET value is counted and answered with
  the unchanged current value.
- MISSION_REQUEST_LIST answers MISSION_COUNT 0; MISSION_CLEAR_ALL and an empty MISSION_COUNT
  are acknowledged; a non-empty upload gets MISSION_ACK UNSUPPORTED.
- FILE_TRANSFER_PROTOCOL: session resets are ACKed, everything else NAKed (FileNotFound for
  path operations), so MAVProxy and MAVSDK fall back to the plain parameter protocol at once.
- TIMESYNC requests (tc1 = 0) are answered with the simulated time in ns.
- SET_MODE (what QGroundControl sends to change the flight mode) runs as DO_SET_MODE with
  custom_mode split into PX4's main and sub mode, and is answered, as PX4 does, with a
  COMMAND_ACK for DO_SET_MODE (176).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from mavswarm.autopilots import ARDUPILOT_STREAM_GROUPS
from sim_backend import px4

if TYPE_CHECKING:
    from sim_backend.vehicle import Vehicle

FTP_ACK, FTP_NAK = 128, 129
FTP_ERR_FAIL, FTP_ERR_INVALID_SESSION, FTP_ERR_UNKNOWN, FTP_ERR_NOT_FOUND = 1, 4, 7, 10
_FTP_PATH_OPS = {3, 4, 6, 8, 9, 10, 11, 12, 13, 14}
_FTP_SESSION_OPS = {5, 7, 15}


def param_value(v: Vehicle, k: int) -> mavlink.MAVLink_message:
    """PARAM_VALUE for parameter index k of vehicle v."""
    spec = v.param_specs[k]
    wire = v.table.encode_param(v.params[spec.name], spec.type)
    return mavlink.MAVLink_param_value_message(
        spec.name.encode(), wire, spec.type, len(v.param_specs), k)


def _param_list(v, msg, now_s) -> list:
    if not v.targets_me(msg):
        return []
    return [param_value(v, k) for k in range(len(v.param_specs))]


def _param_read(v, msg, now_s) -> list:
    if not v.targets_me(msg):
        return []
    k = int(msg.param_index)
    if k < 0:
        k = v.param_index.get(msg.param_id, -1)
    if not 0 <= k < len(v.param_specs):
        v.counts["bad_param"] += 1
        return []
    return [param_value(v, k)]


def _param_set(v, msg, now_s) -> list:
    if not v.targets_me(msg):
        return []
    k = v.param_index.get(msg.param_id, -1)
    if k < 0:
        v.counts["bad_param"] += 1
        return []
    spec = v.param_specs[k]
    value = v.table.decode_param(float(msg.param_value), int(msg.param_type))
    if spec.type != px4.PARAM_REAL32 and math.isfinite(value):
        value = float(round(value))
    if not (math.isfinite(value) and spec.lo <= value <= spec.hi):
        v.counts["bad_param"] += 1
        return [param_value(v, k)]
    v.params[spec.name] = value
    v.apply_speeds()
    return [param_value(v, k)]


def _mission_list(v, msg, now_s) -> list:
    if not v.targets_me(msg):
        return []
    return [mavlink.MAVLink_mission_count_message(
        msg.get_srcSystem(), msg.get_srcComponent(), 0, getattr(msg, "mission_type", 0))]


def _mission_ack(v, msg, result: int) -> mavlink.MAVLink_message:
    return mavlink.MAVLink_mission_ack_message(
        msg.get_srcSystem(), msg.get_srcComponent(), result, getattr(msg, "mission_type", 0))


def _mission_count(v, msg, now_s) -> list:
    if not v.targets_me(msg):
        return []
    return [_mission_ack(v, msg, 0 if int(msg.count) == 0 else 3)]


def _mission_clear(v, msg, now_s) -> list:
    if not v.targets_me(msg):
        return []
    return [_mission_ack(v, msg, 0)]


def ftp_reply(payload: bytes | list) -> bytes:
    """The FTP reply payload (251 bytes) to a request payload: ACK resets, NAK the rest."""
    req = bytes(payload)[:12].ljust(12, b"\0")
    seq = (req[0] | req[1] << 8) + 1
    session, opcode = req[2], req[3]
    if opcode in (1, 2):
        code, size, data = FTP_ACK, 0, b""
    else:
        err = FTP_ERR_NOT_FOUND if opcode in _FTP_PATH_OPS else (
            FTP_ERR_INVALID_SESSION if opcode in _FTP_SESSION_OPS else FTP_ERR_UNKNOWN)
        code, size, data = FTP_NAK, 1, bytes([err])
    head = bytes([seq & 0xFF, (seq >> 8) & 0xFF, session, code, size, opcode, 0, 0, 0, 0, 0, 0])
    return (head + data).ljust(251, b"\0")


def _ftp(v, msg, now_s) -> list:
    if msg.target_system not in (0, v.sysid) or msg.target_component not in (0, 1):
        v.counts["wrong_target"] += 1
        return []
    reply = ftp_reply(msg.payload)
    return [mavlink.MAVLink_file_transfer_protocol_message(
        0, msg.get_srcSystem(), msg.get_srcComponent(), list(reply))]


def _timesync(v, msg, now_s) -> list:
    if int(msg.tc1) != 0:
        return []
    return [mavlink.MAVLink_timesync_message(int(now_s * 1e9), int(msg.ts1))]


def set_mode_message(v: Vehicle, msg: mavlink.MAVLink_message, loss: float) -> list:
    """SET_MODE as DO_SET_MODE (`loss`: the loss clock, for offboard availability)."""
    if not v.targets_me(msg, comp=False):
        return []
    result = v.set_mode_word(float(msg.base_mode), int(msg.custom_mode), loss)
    return [mavlink.MAVLink_command_ack_message(
        176, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())]


def _data_stream(v, msg, now_s) -> list:
    """REQUEST_DATA_STREAM: ArduPilot sets its stream groups' rates (PX4 ignores it)."""
    if v.table.name != "ardupilot" or not v.targets_me(msg):
        return _ignore(v, msg, now_s)
    sid, hz = int(msg.req_stream_id), float(msg.req_message_rate)
    ids = {m for g in ARDUPILOT_STREAM_GROUPS.values() for m in g} if sid == 0 else set(
        ARDUPILOT_STREAM_GROUPS.get(sid, ()))
    interval = 1.0 / hz if msg.start_stop and hz > 0 else math.inf
    for mid in sorted(ids):
        v.a.set_interval(v.i, mid, interval, now_s)
    return []


def _ignore(v, msg, now_s) -> list:
    v.counts["ignored"] += 1
    return []


HANDLERS = {
    "PARAM_REQUEST_LIST": _param_list,
    "PARAM_REQUEST_READ": _param_read,
    "PARAM_SET": _param_set,
    "MISSION_REQUEST_LIST": _mission_list,
    "MISSION_COUNT": _mission_count,
    "MISSION_CLEAR_ALL": _mission_clear,
    "FILE_TRANSFER_PROTOCOL": _ftp,
    "TIMESYNC": _timesync,
    "REQUEST_DATA_STREAM": _data_stream,
    "PING": _ignore,
}
