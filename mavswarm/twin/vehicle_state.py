"""What the twin holds about one vehicle: constants, phases, settings, telemetry, report.

Plain data, no behaviour; `vehicle_session` owns the state machine that fills it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

from pymavlink.dialects.v20 import common as mavlink2

CMD_ARM = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM
CMD_TAKEOFF = mavlink2.MAV_CMD_NAV_TAKEOFF
CMD_LAND = mavlink2.MAV_CMD_NAV_LAND
CMD_SET_MODE = mavlink2.MAV_CMD_DO_SET_MODE
CMD_INTERVAL = mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL
CMD_REQUEST = mavlink2.MAV_CMD_REQUEST_MESSAGE
SERVER_SYSID, SERVER_COMPID = 255, 190  # the twin server's own MAVLink identity
MODE_FLAGS = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
ARMED_FLAG = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
POSITION_ONLY_MASK = 3576  # ignore velocity, acceleration, yaw and yaw rate
GPS_HEALTH = mavlink2.MAV_SYS_STATUS_SENSOR_GPS
PREARM_HEALTH = 0x10000000
ON_GROUND = mavlink2.MAV_LANDED_STATE_ON_GROUND


class Phase(StrEnum):
    """Where a vehicle is in the mission's life cycle."""

    CONNECTING = "connecting"
    GCS = "gcs"  # a GCS on the forward port took the vehicle over: out of the rounds
    PREFLIGHT = "preflight"
    ARMING = "arming"
    CLIMBING = "climbing"
    STREAMING = "streaming"
    READY = "ready"
    LANDING = "landing"
    DONE = "done"
    FAILED = "failed"


@dataclass(frozen=True)
class SessionConfig:
    """Timing and tolerances of one vehicle session, all in the server clock's seconds."""

    layer_alt_m: float = 10.0
    arrival_tolerance_m: float = 1.0
    setpoint_rate_hz: float = 10.0
    heartbeat_timeout_s: float = 3.0
    retry_s: float = 0.5
    attempts: int = 6
    lead_s: float = 1.0
    # the setpoint stream's lead before DO_SET_MODE OFFBOARD (None: lead_s); PX4 wants a
    # stream (> 2 Hz) first, the embedded lockstep emulator one setpoint within COM_OF_LOSS_T
    stream_lead_s: float | None = None
    preflight_timeout_s: float = 60.0
    climb_timeout_s: float = 120.0
    land_retry_s: float = 2.0  # re-send NAV_LAND / DISARM this often until confirmed down
    arm_heartbeat_s: float = 1.5  # arm only right after a heartbeat (the link is alive)
    step_attempts: int = 5
    settle_speed_m_s: float = 0.5  # arrived = within tolerance and slower than this
    virtual_sensor: bool = False
    sensor_name: str = "CHEM"
    streams: tuple[tuple[int, float], ...] = ()  # (message id, rate Hz; 0 = off)
    param_retry_s: float = 1.0  # re-send an unconfirmed PARAM_SET this often


@dataclass
class Report:
    """A fresh report for the round: geodetic position, reading (None for virtual), bytes."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    reading: float | None
    boot_ms: int
    nbytes: int


@dataclass
class Telemetry:
    """The latest of what the vehicle told us."""

    lat_deg: float = math.nan
    lon_deg: float = math.nan
    alt_m: float = math.nan
    rel_alt_m: float = math.nan
    speed_m_s: float = math.nan
    pos_boot_ms: int = -1
    pos_bytes: int = 0
    home_alt_m: float = math.nan
    armed: bool = False
    mode: tuple[int, int] | int = (0, 0)  # the autopilot table's mode key
    landed_state: int = 0
    health: int | None = None
    present: int | None = None
    reading: float = math.nan
    reading_boot_ms: int = -1
    last_boot_ms: int = -1
