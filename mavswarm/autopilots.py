"""Per-autopilot tables, one place for the twin server and the emulator: PX4 and ArduCopter.

Each `Autopilot` says how one firmware family speaks MAVLink where the two differ:
identity (HEARTBEAT autopilot id), custom modes and how they are packed into
HEARTBEAT.custom_mode / DO_SET_MODE, how parameters are encoded in PARAM_VALUE/PARAM_SET, and
the sequences the twin runs: stream requests, start-up (mode before arming, take-off
altitude frame), the flight mode setpoints work in (and whether they must be re-streamed),
landing, and the parameters that make a lost server land the vehicle. `detect(autopilot_id)`
picks the table from a HEARTBEAT; the twin's session runs the same state machine with either.

Facts (docs/twin.md, "PX4 facts" / "ArduPilot facts"; measured on PX4 v1.16 SITL and
ArduCopter 4.5.7 SITL):
- PX4: custom_mode = main << 16 | sub << 24; DO_SET_MODE p1 = custom flag, p2 = main,
  p3 = sub. Streams flow by default (turn off what is not read). NAV_TAKEOFF p7 is AMSL; the
  arm must be followed by the take-off before COM_DISARM_PRFLT; OFFBOARD needs a setpoint
  stream (lost after COM_OF_LOSS_T) that started before the mode switch. Integer parameters
  are byte-wise INT32 in the float field.
- ArduCopter: custom_mode is the mode number (GUIDED 4, LAND 9, BRAKE 17); DO_SET_MODE p1 = 1,
  p2 = number. Nothing but HEARTBEAT streams until SET_MESSAGE_INTERVAL asks. ARM in GUIDED,
  then NAV_TAKEOFF at once with p7 in metres above home (armed on the ground it disarms after
  DISARM_DELAY, 10 s). SET_POSITION_TARGET_GLOBAL_INT is accepted in GUIDED only and held
  indefinitely: one frame per move, no stream. Parameters are plain floats (type kept for
  display). FS_GCS_ENABLE defaults to 0: the twin sets 5 (land) and its 1 Hz GCS heartbeat
  (sysid 255 = SYSID_MYGCS) arms the failsafe: a lost server lands them ~FS_GCS_TIMEOUT later.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

MAV_AUTOPILOT_PX4 = 12
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_TYPE_QUADROTOR = 2
FLAG_CUSTOM = 1  # MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
PARAM_INT8, PARAM_INT16, PARAM_INT32, PARAM_REAL32 = 2, 4, 6, 9
_INT_TYPES = frozenset({1, 2, 3, 4, 5, 6, 7, 8})

Mode = tuple[int, int] | int  # PX4: (main, sub); ArduPilot: the mode number

# ---- PX4 ------------------------------------------------------------------------------------
MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO = 1, 2, 3, 4
MAIN_ACRO, MAIN_OFFBOARD, MAIN_STAB = 5, 6, 7
SUB_READY, SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = 1, 2, 3, 4, 5, 6
PX4_MODES: dict[tuple[int, int], str] = {
    (MAIN_MANUAL, 0): "MANUAL",
    (MAIN_ALTCTL, 0): "ALTCTL",
    (MAIN_POSCTL, 0): "POSCTL",
    (MAIN_AUTO, SUB_READY): "AUTO.READY",
    (MAIN_AUTO, SUB_TAKEOFF): "AUTO.TAKEOFF",
    (MAIN_AUTO, SUB_LOITER): "AUTO.LOITER",
    (MAIN_AUTO, SUB_MISSION): "AUTO.MISSION",
    (MAIN_AUTO, SUB_RTL): "AUTO.RTL",
    (MAIN_AUTO, SUB_LAND): "AUTO.LAND",
    (MAIN_ACRO, 0): "ACRO",
    (MAIN_OFFBOARD, 0): "OFFBOARD",
    (MAIN_STAB, 0): "STABILIZED",
}
PX4_HOLD = (MAIN_AUTO, SUB_LOITER)
PX4_TAKEOFF = (MAIN_AUTO, SUB_TAKEOFF)
PX4_LAND = (MAIN_AUTO, SUB_LAND)
PX4_RTL = (MAIN_AUTO, SUB_RTL)
PX4_OFFBOARD = (MAIN_OFFBOARD, 0)
PX4_POSCTL = (MAIN_POSCTL, 0)


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4 custom_mode word for (main, sub)."""
    return (main << 16) | (sub << 24)


def px4_split_custom_mode(value: int) -> tuple[int, int]:
    """(main, sub) of a PX4 custom_mode word."""
    return (value >> 16) & 0xFF, (value >> 24) & 0xFF


# ---- ArduCopter -----------------------------------------------------------------------------
AC_STABILIZE, AC_ACRO, AC_ALT_HOLD, AC_AUTO, AC_GUIDED, AC_LOITER = 0, 1, 2, 3, 4, 5
AC_RTL, AC_CIRCLE, AC_LAND, AC_DRIFT, AC_SPORT, AC_POSHOLD = 6, 7, 9, 11, 13, 16
AC_BRAKE, AC_SMART_RTL = 17, 21
COPTER_MODES: dict[int, str] = {
    AC_STABILIZE: "STABILIZE", AC_ACRO: "ACRO", AC_ALT_HOLD: "ALT_HOLD", AC_AUTO: "AUTO",
    AC_GUIDED: "GUIDED", AC_LOITER: "LOITER", AC_RTL: "RTL", AC_CIRCLE: "CIRCLE",
    AC_LAND: "LAND", AC_DRIFT: "DRIFT", AC_SPORT: "SPORT", AC_POSHOLD: "POSHOLD",
    AC_BRAKE: "BRAKE", AC_SMART_RTL: "SMART_RTL",
}


# ---- parameters -----------------------------------------------------------------------------
def encode_param_bytewise(value: float, ptype: int) -> float:
    """PX4: the float carried in PARAM_VALUE for an integer type is its INT32 bytes."""
    if ptype in _INT_TYPES:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_param_bytewise(wire: float, ptype: int) -> float:
    """Inverse of `encode_param_bytewise` (a PARAM_SET value of type `ptype`)."""
    if ptype in _INT_TYPES:
        return float(struct.unpack("<i", struct.pack("<f", wire))[0])
    return float(wire)


def encode_param_cast(value: float, ptype: int) -> float:
    """ArduPilot: every parameter travels as its float value (the type is for display)."""
    return float(value)


def decode_param_cast(wire: float, ptype: int) -> float:
    """ArduPilot: the float is the value."""
    return float(wire)


@dataclass(frozen=True)
class Autopilot:
    """How one autopilot family is flown over MAVLink (see the module docstring)."""

    name: str  # "px4" | "ardupilot"
    mav_autopilot: int
    modes: dict
    hold: Mode  # stop and hold where it is
    land: Mode
    flight: Mode  # the mode position setpoints fly in (OFFBOARD / GUIDED)
    arm_in: Mode | None  # set this mode before arming (None: arm in any)
    takeoff_relative: bool  # NAV_TAKEOFF p7 in metres above home (else AMSL)
    restream_setpoints: bool  # setpoints must be re-sent to keep the flight mode
    hold_before_land: bool  # send `hold` before the landing command
    land_by_mode: bool  # land with DO_SET_MODE(land) (else MAV_CMD_NAV_LAND)
    streams_by_default: bool  # telemetry flows unasked (turn off what the twin does not read)
    ready_timeout_s: float  # at least this long from the first heartbeat to ready to arm
    arm_attempts: int  # at least this many arm / take-off attempts (0: the session's own)
    command_pad: float  # value of unused COMMAND_LONG params
    failsafe_params: tuple[tuple[str, float, int], ...] = ()  # (name, value, MAV_PARAM_TYPE)
    bytewise_params: bool = True

    def custom_mode(self, mode: Mode) -> int:
        """HEARTBEAT.custom_mode word of `mode`."""
        if self.name == "px4":
            return px4_custom_mode(*mode)
        return int(mode)

    def split_mode(self, custom_mode: int) -> Mode:
        """The mode key of a HEARTBEAT.custom_mode word."""
        if self.name == "px4":
            return px4_split_custom_mode(custom_mode)
        return int(custom_mode)

    def mode_name(self, mode: Mode) -> str:
        """Name of `mode` ('UNKNOWN' for one not in the table)."""
        return self.modes.get(mode, "UNKNOWN")

    def mode_by_name(self, name: str) -> Mode | None:
        """The mode key called `name` (case-insensitive), or None."""
        up = name.upper()
        return next((m for m, n in self.modes.items() if n == up), None)

    def set_mode_params(self, mode: Mode, armed_flag: int = 0) -> tuple[float, ...]:
        """DO_SET_MODE p1..p3 that select `mode` (`armed_flag` is or-ed into p1 for PX4)."""
        if self.name == "px4":
            main, sub = mode
            return (FLAG_CUSTOM | armed_flag, main, sub)
        return (FLAG_CUSTOM, int(mode), 0.0)

    def takeoff_p7(self, home_amsl_m: float, layer_m: float) -> float:
        """NAV_TAKEOFF param 7 for a climb to `layer_m` above a home at `home_amsl_m`."""
        return layer_m if self.takeoff_relative else home_amsl_m + layer_m

    def encode_param(self, value: float, ptype: int) -> float:
        """The float PARAM_SET / PARAM_VALUE carries for `value` of type `ptype`."""
        enc = encode_param_bytewise if self.bytewise_params else encode_param_cast
        return enc(value, ptype)

    def decode_param(self, wire: float, ptype: int) -> float:
        """Inverse of `encode_param`."""
        dec = decode_param_bytewise if self.bytewise_params else decode_param_cast
        return dec(wire, ptype)

    def pad(self, params: tuple[float, ...]) -> tuple[float, ...]:
        """`params` padded to the 7 of a COMMAND_LONG with this autopilot's filler."""
        return tuple(float(p) for p in params) + (self.command_pad,) * (7 - len(params))


PX4 = Autopilot(
    name="px4", mav_autopilot=MAV_AUTOPILOT_PX4, modes=PX4_MODES, hold=PX4_HOLD, land=PX4_LAND,
    flight=PX4_OFFBOARD, arm_in=None, takeoff_relative=False, restream_setpoints=True,
    hold_before_land=True, land_by_mode=False, streams_by_default=True, ready_timeout_s=0.0,
    arm_attempts=0, command_pad=math.nan, bytewise_params=True)
ARDUPILOT = Autopilot(
    name="ardupilot", mav_autopilot=MAV_AUTOPILOT_ARDUPILOTMEGA, modes=COPTER_MODES,
    hold=AC_BRAKE, land=AC_LAND, flight=AC_GUIDED, arm_in=AC_GUIDED, takeoff_relative=True,
    restream_setpoints=False, hold_before_land=False, land_by_mode=True,
    streams_by_default=False, ready_timeout_s=150.0, arm_attempts=8, command_pad=0.0,
    failsafe_params=(("SYSID_MYGCS", 255.0, PARAM_INT16), ("FS_GCS_ENABLE", 5.0, PARAM_INT8)),
    bytewise_params=False)
AUTOPILOTS = {PX4.name: PX4, ARDUPILOT.name: ARDUPILOT}
_BY_ID = {PX4.mav_autopilot: PX4, ARDUPILOT.mav_autopilot: ARDUPILOT}


def detect(mav_autopilot: int) -> Autopilot:
    """The table for a HEARTBEAT's autopilot field; anything but ArduPilot is flown as PX4
    (the generic MAVLink dialect PX4 follows)."""
    return _BY_ID.get(int(mav_autopilot), PX4)


# ArduPilot's REQUEST_DATA_STREAM groups (Copter's GCS_MAVLink stream lists, the part the
# emulator publishes): stream id -> message ids
ARDUPILOT_STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    1: (),  # RAW_SENSORS
    2: (1, 24, 87),  # EXTENDED_STATUS: SYS_STATUS, GPS_RAW_INT, POSITION_TARGET_GLOBAL_INT
    3: (),  # RC_CHANNELS
    6: (33, 32),  # POSITION: GLOBAL_POSITION_INT, LOCAL_POSITION_NED
    10: (30,),  # EXTRA1: ATTITUDE
    11: (74,),  # EXTRA2: VFR_HUD
    12: (147, 245),  # EXTRA3: BATTERY_STATUS, EXTENDED_SYS_STATE
}
