"""ArduCopter personality of the emulator: identity, modes, parameters, GUIDED semantics.

What a client sees (as ArduCopter 4.5.7 SITL, `mavswarm.autopilots` and docs/twin.md,
"ArduPilot facts"): HEARTBEAT autopilot 3 (ARDUPILOTMEGA), type 2, custom_mode = the Copter
mode number, booting in STABILIZE; no telemetry but HEARTBEAT until SET_MESSAGE_INTERVAL or
REQUEST_DATA_STREAM asks; parameters as plain floats (no byte-wise encoding).

Behaviour, mapped onto the emulator's PX4-shaped motion states (`Vehicle.mode`):
- not ready to arm for `ready_delay_s` (sim) after boot: SYS_STATUS without the pre-arm and
  GPS health bits, GPS fix 1, ARM answered FAILED with a "PreArm:" STATUSTEXT; then
  "EKF3 IMU0 is using GPS", fix 6.
- GUIDED (4): holds where it is; SET_POSITION_TARGET_* accepted only in GUIDED (ignored in
  any other mode, no reply) and a position target is held indefinitely; a velocity target
  stops after GUID_TIMEOUT (3 s) and holds there. NAV_TAKEOFF only armed in GUIDED, p7 in
  metres above home (FAILED otherwise); GUIDED stays the mode during the climb.
- armed on the ground without a take-off: disarms after DISARM_DELAY (10 s).
- LAND (9, also MAV_CMD_NAV_LAND), RTL (6) and SMART_RTL (21, flown as RTL): land, disarm on
  touchdown, stay in that mode. BRAKE (17), LOITER (5), POSHOLD (16), ALT_HOLD (2),
  STABILIZE (0): hold. LAND, RTL and AUTO cannot be armed in; AUTO (no mission) is refused.
- GCS failsafe: FS_GCS_ENABLE (0 = off, as ArduPilot's default); when on, armed, and a
  HEARTBEAT from SYSID_MYGCS was seen, FS_GCS_TIMEOUT seconds (loss clock) without one
  lands (5), or returns (1, 3, 4, 6); on the ground it disarms.
"""

from __future__ import annotations

import math

import numpy as np

from mavswarm import autopilots as ap
from sim_backend import commands, px4
from sim_backend.px4 import ParamSpec
from sim_backend.vehicle import Vehicle

INF = math.inf
TABLE = ap.ARDUPILOT
PARAM_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("ARMING_CHECK", 1, 0, 2**31 - 1, px4.PARAM_INT32),
    ParamSpec("DISARM_DELAY", 10, 0, 127, ap.PARAM_INT8),
    ParamSpec("FRAME_CLASS", 1, 0, 15, ap.PARAM_INT8),
    ParamSpec("FRAME_TYPE", 1, 0, 18, ap.PARAM_INT8),
    ParamSpec("FS_GCS_ENABLE", 0, 0, 7, ap.PARAM_INT8),
    ParamSpec("FS_GCS_TIMEOUT", 5.0, 2.0, 120.0),
    ParamSpec("GUID_TIMEOUT", 3.0, 0.1, 5.0),
    ParamSpec("LAND_SPEED", 50, 30, 200, ap.PARAM_INT16),
    ParamSpec("RTL_ALT", 1500, 200, 300000, px4.PARAM_INT32),
    ParamSpec("SYSID_MYGCS", 255, 1, 255, ap.PARAM_INT16),
    ParamSpec("SYSID_THISMAV", 1, 1, 255, ap.PARAM_INT16),
    ParamSpec("WPNAV_SPEED", 1000.0, 10.0, 2000.0),
    ParamSpec("WPNAV_SPEED_DN", 150.0, 10.0, 500.0),
    ParamSpec("WPNAV_SPEED_UP", 250.0, 10.0, 1000.0),
)
PARAM_INDEX = {p.name: k for k, p in enumerate(PARAM_SPECS)}
# MISSION_FLOAT | PARAM_FLOAT | MISSION_INT | COMMAND_INT | SET_POSITION_TARGET_LOCAL_NED |
# SET_POSITION_TARGET_GLOBAL_INT | FLIGHT_TERMINATION | COMPASS_CALIBRATION | MAVLINK2 |
# MISSION_FENCE | MISSION_RALLY: ArduPilot's set (no PARAM_ENCODE_BYTEWISE)
CAPABILITIES = 0x1 | 0x2 | 0x4 | 0x8 | 0x80 | 0x100 | 0x800 | 0x1000 | 0x2000 | 0x4000 | 0x8000
FLIGHT_SW_VERSION = (4 << 24) | (5 << 16) | (7 << 8) | 0xFF  # "ArduCopter V4.5.7 official"
HEALTH_NOT_READY = px4.SENSOR_BITS & ~(0x10000000 | 0x20)  # no pre-arm pass, no GPS
FIX_NONE, FIX_READY = 1, 6
_HOLD_MODES = {ap.AC_BRAKE, ap.AC_LOITER, ap.AC_POSHOLD, ap.AC_ALT_HOLD, ap.AC_STABILIZE,
               ap.AC_SPORT, ap.AC_DRIFT, ap.AC_ACRO, ap.AC_CIRCLE}
_NOT_ARMABLE = {ap.AC_LAND, ap.AC_RTL, ap.AC_SMART_RTL, ap.AC_AUTO}
_FS_ACTIONS = {1: ap.AC_RTL, 2: ap.AC_RTL, 3: ap.AC_RTL, 4: ap.AC_RTL, 5: ap.AC_LAND,
               6: ap.AC_RTL, 7: ap.AC_LAND}


class ArduCopterVehicle(Vehicle):
    """A `Vehicle` that speaks and behaves as ArduCopter (see the module docstring)."""

    table = TABLE
    param_specs = PARAM_SPECS
    param_index = PARAM_INDEX
    sysid_param = "SYSID_THISMAV"

    def __init__(self, index: int, arrays, params: dict | None = None,
                 ready_delay_s: float = 2.0) -> None:
        self.ap_mode = ap.AC_STABILIZE
        self.ready_s = float(ready_delay_s)
        self.ready = False
        self.ground_armed_s = INF  # armed on the ground since (auto-disarm)
        self.vel_sp_s = -INF  # loss time of the last velocity target (GUID_TIMEOUT)
        self.gcs_seen = False
        super().__init__(index, arrays, params)
        a, i = arrays, index
        a.custom_mode[i] = ap.AC_STABILIZE
        a.health_bits[i] = HEALTH_NOT_READY
        a.fix_type[i] = FIX_NONE
        self.wake_s = self.ready_s

    # ----- state -----------------------------------------------------------------------------
    @property
    def guided(self) -> bool:
        """In GUIDED (also while climbing after NAV_TAKEOFF)."""
        return self.ap_mode == ap.AC_GUIDED

    def mode_label(self) -> str:
        """ArduCopter's name of the current mode."""
        return TABLE.mode_name(self.ap_mode)

    def apply_speeds(self) -> None:
        """Speed limits from WPNAV_SPEED(_UP/_DN) and LAND_SPEED (cm/s)."""
        b, i, p = self.a.bodies, self.i, self.params
        b.h_speed_m_s[i] = p["WPNAV_SPEED"] / 100.0
        b.up_speed_m_s[i] = p["WPNAV_SPEED_UP"] / 100.0
        landing = self.mode == px4.LAND or self.rtl_phase == "descend"
        b.down_speed_m_s[i] = (p["LAND_SPEED"] if landing else p["WPNAV_SPEED_DN"]) / 100.0

    def set_mode(self, mode: tuple[int, int], landed_override: int = 0) -> None:
        """Enter the motion state `mode`; the reported mode stays the Copter mode."""
        super().set_mode(mode, landed_override)
        self.a.custom_mode[self.i] = self.ap_mode

    def enter_copter_mode(self, number: int) -> int:
        """DO_SET_MODE / SET_MODE to Copter mode `number`; a MAV_RESULT."""
        if number not in TABLE.modes or number == ap.AC_AUTO:
            return px4.RESULT_FAILED
        if number == self.ap_mode:
            return px4.RESULT_ACCEPTED
        self.ap_mode = number
        if number == ap.AC_GUIDED:
            self.sp = None
            self.set_mode(px4.OFFBOARD)
            self.hold_here()
        elif number == ap.AC_LAND:
            if self.armed or self.height_m >= 0.3:
                commands.enter(self, px4.LAND)
            else:
                self.set_mode(px4.HOLD)
        elif number in (ap.AC_RTL, ap.AC_SMART_RTL):
            if self.armed:
                commands.enter(self, px4.RTL)
            else:
                self.set_mode(px4.HOLD)
        else:
            self.set_mode(px4.HOLD)
            self.hold_here()
        return px4.RESULT_ACCEPTED

    def set_mode_word(self, base: float, custom: int, loss: float) -> int:
        """SET_MODE: the custom mode is the Copter mode number."""
        if not int(base) & px4.FLAG_CUSTOM:
            return px4.RESULT_DENIED
        return self.enter_copter_mode(int(custom))

    def set_armed(self, armed: bool) -> None:
        """Arm / disarm; the Copter mode is kept (LAND stays LAND after touchdown)."""
        mode = self.ap_mode
        super().set_armed(armed)
        self.ap_mode = mode
        self.a.custom_mode[self.i] = mode
        self.ground_armed_s = INF
        if armed and self.mode == px4.OFFBOARD:
            self.hold_here()

    def offboard_available(self, loss_now_s: float) -> bool:
        """GUIDED needs no stream: a position target is held; a velocity one times out."""
        return True

    # ----- input -----------------------------------------------------------------------------
    def handle(self, msg, now_s: float, loss_now_s: float | None = None) -> list:
        """As `Vehicle.handle`; HEARTBEATs from SYSID_MYGCS feed the GCS failsafe."""
        if msg.get_type() == "HEARTBEAT":
            loss = now_s if loss_now_s is None else loss_now_s
            self.counts["rx_HEARTBEAT"] += 1
            self.wake_s = -INF
            if msg.get_srcSystem() == int(self.params["SYSID_MYGCS"]):
                self.last_gcs_loss = loss
                self.gcs_seen = True
                self.dll_fired = False
            return []
        return super().handle(msg, now_s, loss_now_s)

    def _store_setpoint(self, use_vel: bool, vec: np.ndarray, msg, loss: float) -> list:
        if not self.guided:
            self.counts["ignored_setpoint"] += 1  # silently, as ArduCopter outside GUIDED
            return []
        if self.mode == px4.TAKEOFF:  # a target during the climb ends the take-off
            self.set_mode(px4.OFFBOARD)
        self.vel_sp_s = loss if use_vel else -INF
        return super()._store_setpoint(use_vel, vec, msg, loss)

    # ----- time ------------------------------------------------------------------------------
    def tick(self, now_s: float, loss_now_s: float | None = None) -> list:
        """Readiness, auto-disarm, GUID_TIMEOUT, GCS failsafe, then the motion states."""
        loss = now_s if loss_now_s is None else loss_now_s
        out: list = []
        if not self.ready and now_s >= self.ready_s:
            self.ready = True
            self.a.health_bits[self.i] = px4.SENSOR_BITS
            self.a.fix_type[self.i] = FIX_READY
            out.append(self.statustext("EKF3 IMU0 is using GPS"))
        out += super().tick(now_s, loss_now_s)
        if not self.ready:
            self.wake_s = min(self.wake_s, self.ready_s)
        self._tick_disarm(now_s, out)
        if self.armed and self.vel_sp_s > -INF:
            if loss - self.vel_sp_s > self.params["GUID_TIMEOUT"]:
                self.vel_sp_s = -INF
                self.sp = None
                self.hold_here()
            else:
                self.wake_s = min(self.wake_s, now_s + 0.1)
        return out

    def _tick_takeoff(self, out: list) -> None:
        self.wake_s = -INF
        if abs(self.pos_m[2] - self.a.bodies.target_m[self.i, 2]) < 0.05:
            self.set_mode(px4.OFFBOARD)  # GUIDED holds the take-off point
            self.hold_here()

    def _tick_offboard(self, now_s: float, loss: float, out: list) -> None:
        return  # GUIDED has no setpoint-loss failsafe

    def _tick_disarm(self, now_s: float, out: list) -> None:
        on_ground = self.height_m < 0.3 and self.mode != px4.TAKEOFF
        if not (self.armed and on_ground and self.touchdown_s == INF):
            self.ground_armed_s = INF
            return
        if self.ground_armed_s == INF:
            self.ground_armed_s = now_s
        delay = float(self.params["DISARM_DELAY"])
        if delay > 0 and now_s >= self.ground_armed_s + delay:
            self.set_armed(False)
            out.append(self.statustext("Disarming motors"))
        elif delay > 0:
            self.wake_s = min(self.wake_s, self.ground_armed_s + delay)

    def _tick_landing(self, now_s: float, out: list) -> None:
        self.wake_s = -INF
        if self.height_m < 0.05 and self.armed:
            self.a.landed_override[self.i] = px4.LANDED_ON_GROUND
            self.set_armed(False)  # ArduCopter disarms on touchdown in LAND / RTL
            out.append(self.statustext("Disarming motors"))

    def _tick_datalink(self, now_s: float, loss: float, out: list) -> None:
        action = int(self.params["FS_GCS_ENABLE"])
        if action == 0 or not self.armed or not self.gcs_seen or self.last_gcs_loss is None:
            return
        self.wake_s = min(self.wake_s, now_s + 0.2)
        if self.dll_fired or loss - self.last_gcs_loss <= self.params["FS_GCS_TIMEOUT"]:
            return
        self.dll_fired = True
        out.append(self.statustext("GCS Failsafe", severity=2))
        if self.height_m < 0.3:
            self.set_armed(False)
        else:
            self.enter_copter_mode(_FS_ACTIONS.get(action, ap.AC_LAND))


# ----- commands (COMMAND_LONG / COMMAND_INT) ---------------------------------------------------
def _arm(v: ArduCopterVehicle, msg, p, now_s, loss) -> int:
    force = p[1] == px4.FORCE_MAGIC
    if p[0] == 1.0:
        if v.armed:
            return px4.RESULT_ACCEPTED
        if not v.ready and not force:
            v.pending_text = "PreArm: EKF3 still initialising"
            return px4.RESULT_FAILED
        if v.ap_mode in _NOT_ARMABLE and not force:
            v.pending_text = "Arm: Mode not armable"
            return px4.RESULT_FAILED
        v.set_armed(True)
        return px4.RESULT_ACCEPTED
    if p[0] == 0.0:
        if v.armed and v.height_m > 0.3 and not force:
            return px4.RESULT_FAILED
        if v.armed:
            v.set_armed(False)
        return px4.RESULT_ACCEPTED
    v.counts["bad_value"] += 1
    return px4.RESULT_DENIED


def _takeoff(v: ArduCopterVehicle, msg, p, now_s, loss) -> int:
    alt = p[6]
    if not (v.armed and v.guided) or not math.isfinite(alt) or alt <= 0:
        return px4.RESULT_FAILED
    if v.height_m > 0.3 and v.mode != px4.TAKEOFF:
        return px4.RESULT_FAILED  # already flying
    b, i = v.a.bodies, v.i
    up = float(v.a.home_m[i, 2]) + alt  # metres above home (frame ignored, as Copter)
    v.set_mode(px4.TAKEOFF, px4.LANDED_TAKEOFF)
    v.set_target(np.array([b.pos_m[i, 0], b.pos_m[i, 1], up]))
    return px4.RESULT_ACCEPTED


def _do_set_mode(v: ArduCopterVehicle, msg, p, now_s, loss) -> int:
    if not (math.isfinite(p[0]) and math.isfinite(p[1])):
        v.counts["bad_value"] += 1
        return px4.RESULT_DENIED
    return v.set_mode_word(p[0], int(p[1]), loss)


def _land(v, msg, p, now_s, loss) -> int:
    return v.enter_copter_mode(ap.AC_LAND)


def _rtl(v, msg, p, now_s, loss) -> int:
    return v.enter_copter_mode(ap.AC_RTL)


COMMANDS = {**commands.HANDLERS, 400: _arm, 22: _takeoff, 176: _do_set_mode, 21: _land,
            20: _rtl}
ArduCopterVehicle.command_handlers = COMMANDS
