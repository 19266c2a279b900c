"""PX4 personality of the emulator: results, landed states, sensor bits, capabilities, params.

The modes and their encoding (custom_mode = main << 16 | sub << 24) come from the shared
tables in `mavswarm.autopilots`, re-exported here. The parameter table is a small
PX4-named set with PX4 defaults; integer parameters use PX4's byte-wise INT32 encoding in the
float field of PARAM_VALUE / PARAM_SET.
"""

from __future__ import annotations

from dataclasses import dataclass

# the modes and their encoding live in the shared per-autopilot tables
from mavswarm.autopilots import (
    MAIN_ACRO,
    MAIN_ALTCTL,
    MAIN_AUTO,
    MAIN_MANUAL,
    MAIN_OFFBOARD,
    MAIN_POSCTL,
    MAIN_STAB,
    SUB_LAND,
    SUB_LOITER,
    SUB_MISSION,
    SUB_READY,
    SUB_RTL,
    SUB_TAKEOFF,
)
from mavswarm.autopilots import PX4 as TABLE
from mavswarm.autopilots import PX4_HOLD as HOLD
from mavswarm.autopilots import PX4_LAND as LAND
from mavswarm.autopilots import PX4_MODES as MODE_NAMES
from mavswarm.autopilots import PX4_OFFBOARD as OFFBOARD
from mavswarm.autopilots import PX4_POSCTL as POSCTL
from mavswarm.autopilots import PX4_RTL as RTL
from mavswarm.autopilots import PX4_TAKEOFF as TAKEOFF
from mavswarm.autopilots import decode_param_bytewise as decode_param
from mavswarm.autopilots import encode_param_bytewise as encode_param
from mavswarm.autopilots import px4_custom_mode as custom_mode
from mavswarm.autopilots import px4_split_custom_mode as split_custom_mode

__all__ = ["MAIN_ACRO", "MAIN_ALTCTL", "MAIN_AUTO", "MAIN_MANUAL", "MAIN_OFFBOARD",
           "MAIN_POSCTL", "MAIN_STAB", "SUB_LAND", "SUB_LOITER", "SUB_MISSION", "SUB_READY",
           "SUB_RTL", "SUB_TAKEOFF", "TABLE", "HOLD", "LAND", "MODE_NAMES", "OFFBOARD",
           "POSCTL", "RTL", "TAKEOFF", "custom_mode", "split_custom_mode", "mode_name",
           "encode_param", "decode_param"]


def mode_name(main: int, sub: int = 0) -> str:
    """PX4 name of (main, sub), or 'UNKNOWN'."""
    return MODE_NAMES.get((main, sub), "UNKNOWN")


# MAVLink enums used here
MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, MAV_TYPE_GCS = 2, 12, 6
MAV_STATE_STANDBY, MAV_STATE_ACTIVE = 3, 4
FLAG_CUSTOM, FLAG_ARMED = 1, 128
RESULT_ACCEPTED, RESULT_TEMP_REJECTED, RESULT_DENIED = 0, 1, 2
RESULT_UNSUPPORTED, RESULT_FAILED = 3, 4
LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING = 1, 2, 3, 4
FORCE_MAGIC = 21196

SENSOR_BITS = (
    0x1 | 0x2 | 0x4 | 0x8 | 0x20  # gyro, accel, mag, abs pressure, GPS
    | 0x8000 | 0x200000 | 0x2000000  # motor outputs, AHRS, battery
    | 0x10000000  # pre-arm check passed
)
# MISSION_FLOAT | PARAM_FLOAT | MISSION_INT | COMMAND_INT | PARAM_ENCODE_BYTEWISE |
# SET_POSITION_TARGET_LOCAL_NED | SET_POSITION_TARGET_GLOBAL_INT | MAVLINK2: PX4's set
# (mavlink_main.cpp) without what the emulator does not do (FTP, which it NAKs, fence and rally
# uploads, attitude/actuator targets, flight termination)
CAPABILITIES = 0x1 | 0x2 | 0x4 | 0x8 | 0x10 | 0x80 | 0x100 | 0x2000
FLIGHT_SW_VERSION = (1 << 24) | (16 << 16) | (0 << 8) | 0xFF  # "PX4 v1.16.0 official"

PARAM_REAL32, PARAM_INT32 = 9, 6
INT32_MAX = 2**31 - 1


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: PX4 name, default, inclusive range and MAV_PARAM_TYPE."""

    name: str
    default: float
    lo: float
    hi: float
    type: int = PARAM_REAL32


PARAM_SPECS: tuple[ParamSpec, ...] = (
    # as PX4 SITL's SIH quadrotor: QGroundControl finds the autopilot's parameters by
    # SYS_AUTOSTART, and reads its setup as complete from the sensor ids and COM_RC_IN_MODE 1
    # (no RC); they change nothing in the emulator
    ParamSpec("CAL_ACC0_ID", 1310988, 0, INT32_MAX, PARAM_INT32),
    ParamSpec("CAL_GYRO0_ID", 1310988, 0, INT32_MAX, PARAM_INT32),
    ParamSpec("CAL_MAG0_ID", 197388, 0, INT32_MAX, PARAM_INT32),
    ParamSpec("COM_DISARM_LAND", 2.0, -1.0, 20.0),
    ParamSpec("COM_DL_LOSS_T", 10, 5, 300, PARAM_INT32),
    ParamSpec("COM_OF_LOSS_T", 1.0, 0.0, 60.0),
    ParamSpec("COM_RC_IN_MODE", 1, 0, 4, PARAM_INT32),
    ParamSpec("MAV_SYS_ID", 1, 1, 254, PARAM_INT32),
    ParamSpec("MIS_TAKEOFF_ALT", 2.5, 0.0, 1000.0),
    ParamSpec("MPC_LAND_SPEED", 0.7, 0.6, 4.0),
    ParamSpec("MPC_TKO_SPEED", 1.5, 1.0, 5.0),
    ParamSpec("MPC_XY_CRUISE", 5.0, 0.5, 20.0),
    ParamSpec("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0),
    ParamSpec("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0),
    ParamSpec("NAV_ACC_RAD", 2.0, 0.05, 200.0),
    ParamSpec("NAV_DLL_ACT", 0, 0, 3, PARAM_INT32),
    ParamSpec("RTL_RETURN_ALT", 60.0, 0.0, 150.0),
    ParamSpec("SYS_AUTOSTART", 10040, 0, 9999999, PARAM_INT32),
)
PARAM_INDEX = {p.name: k for k, p in enumerate(PARAM_SPECS)}
