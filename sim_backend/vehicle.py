"""PX4-like protocol state machine of one vehicle: decoded messages and the clock in, messages out.

No sockets, no asyncio: `handle(msg, now_s, loss_now_s)` takes one decoded pymavlink message and
returns the replies; `tick(now_s, loss_now_s)` runs mode transitions (take-off reached, touchdown,
auto-disarm, offboard loss, data-link loss) and returns unsolicited messages. `now_s` is simulated
time; `loss_now_s` is the clock loss timeouts (COM_OF_LOSS_T, COM_DL_LOSS_T) run on, which the
fleet keeps in wall-clock terms as PX4's rcS does (default: `now_s`). Telemetry streams are not
produced here: the fleet publishes them vectorised from the shared `FleetArrays`, which this class
keeps up to date (mode word, armed flag, targets, home).

Behaviour summary (see also docs in `commands` and `services`): boots disarmed in AUTO.LOITER;
OFFBOARD only while setpoints arrived within COM_OF_LOSS_T, falling back to HOLD (AUTO.LOITER)
when they stop; after touchdown (LAND, RTL) it disarms after COM_DISARM_LAND and returns to HOLD.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from mavswarm.geodesy import latlon_to_ne_scalar
from sim_backend import commands, px4, services
from sim_backend.state import FleetArrays

INF = math.inf


class Vehicle:
    """Protocol state of vehicle `index` of `arrays` (which it updates in place)."""

    def __init__(self, index: int, arrays: FleetArrays, params: dict | None = None) -> None:
        self.i = index
        self.a = arrays
        self.sysid = int(arrays.sysid[index])
        self.params = {p.name: float(p.default) for p in px4.PARAM_SPECS}
        self.params["MAV_SYS_ID"] = float(self.sysid)
        self.params.update(params or {})
        self.counts: Counter = Counter()
        self.mode = px4.HOLD
        self.wake_s = 0.0
        self.last_sp_loss = -INF
        self.sp: tuple | None = None  # (use_vel, vec NEU, yaw or None, type_mask)
        self.rtl_phase = ""
        self.touchdown_s = INF
        self.last_gcs_loss: float | None = None
        self.dll_fired = False
        self.apply_speeds()

    # ----- state helpers -------------------------------------------------------------------
    @property
    def armed(self) -> bool:
        """Whether the vehicle is armed."""
        return bool(self.a.bodies.armed[self.i])

    @property
    def pos_m(self) -> np.ndarray:
        """True position (3,) north/east/up from the fleet origin."""
        return self.a.bodies.pos_m[self.i]

    @property
    def height_m(self) -> float:
        """Height above ground (m)."""
        return float(self.a.bodies.pos_m[self.i, 2] - self.a.bodies.ground_m[self.i])

    def apply_speeds(self) -> None:
        """Write speed limits for the current mode from the parameters into the kinematics."""
        b, i, p = self.a.bodies, self.i, self.params
        b.h_speed_m_s[i] = p["MPC_XY_CRUISE"]
        taking_off = self.mode == px4.TAKEOFF
        b.up_speed_m_s[i] = p["MPC_TKO_SPEED"] if taking_off else p["MPC_Z_VEL_MAX_UP"]
        landing = self.mode == px4.LAND or self.rtl_phase == "descend"
        b.down_speed_m_s[i] = p["MPC_LAND_SPEED"] if landing else p["MPC_Z_VEL_MAX_DN"]

    def set_target(self, target_m: np.ndarray) -> None:
        """Fly to `target_m` (3,) north/east/up (position control)."""
        self.a.bodies.target_m[self.i] = target_m
        self.a.bodies.use_vel[self.i] = False
        self.a.sp_type_mask[self.i] = 0x9F8

    def hold_here(self) -> None:
        """Hold the current position (on the ground: stay)."""
        self.set_target(self.pos_m.copy())

    def set_mode(self, mode: tuple[int, int], landed_override: int = 0) -> None:
        """Enter `mode` (main, sub): mode word, landed override, speed limits."""
        self.mode = mode
        self.rtl_phase = "climb" if mode == px4.RTL else ""
        self.a.custom_mode[self.i] = px4.custom_mode(*mode)
        self.a.landed_override[self.i] = landed_override
        self.apply_speeds()
        self.wake_s = -INF

    def set_armed(self, armed: bool) -> None:
        """Arm or disarm; arming resets HOME_POSITION to the current position, as PX4."""
        i = self.i
        self.a.bodies.armed[i] = armed
        self.a.base_mode[i] = px4.FLAG_CUSTOM | (px4.FLAG_ARMED if armed else 0)
        self.a.system_status[i] = px4.MAV_STATE_ACTIVE if armed else px4.MAV_STATE_STANDBY
        if armed:
            self.a.home_m[i] = self.pos_m
            if self.mode == px4.OFFBOARD:
                self.apply_setpoint()
            else:
                self.hold_here()
        elif self.mode in (px4.LAND, px4.RTL, px4.TAKEOFF):
            self.set_mode(px4.HOLD)
        self.touchdown_s = INF
        self.wake_s = -INF

    def offboard_available(self, loss_now_s: float) -> bool:
        """A setpoint arrived within COM_OF_LOSS_T (on the loss clock)."""
        timeout = self.params["COM_OF_LOSS_T"]
        return self.sp is not None and loss_now_s - self.last_sp_loss <= timeout

    def apply_setpoint(self) -> None:
        """Make the stored offboard setpoint the active control target."""
        if self.sp is None:
            return
        use_vel, vec, yaw, mask = self.sp
        b, i = self.a.bodies, self.i
        if use_vel:
            b.vel_cmd_m_s[i] = vec
        else:
            b.target_m[i] = vec
            b.vel_cmd_m_s[i] = 0.0
        b.use_vel[i] = use_vel
        if yaw is not None:
            b.yaw_rad[i] = yaw
        self.a.sp_type_mask[i] = mask

    @staticmethod
    def statustext(text: str, severity: int = 6) -> mavlink.MAVLink_message:
        """A STATUSTEXT message (severity 6 = INFO)."""
        return mavlink.MAVLink_statustext_message(severity, text.encode()[:50], 0, 0)

    # ----- input -----------------------------------------------------------------------------
    def targets_me(self, msg: mavlink.MAVLink_message, comp: bool = True) -> bool:
        """True if msg's target_system (and target_component) address this vehicle; else counted."""
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0) if comp else 0
        if ts in (0, self.sysid) and tc in (0, 1):
            return True
        self.counts["wrong_target"] += 1
        return False

    def handle(self, msg: mavlink.MAVLink_message, now_s: float,
               loss_now_s: float | None = None) -> list:
        """Replies to one decoded message received at `now_s`."""
        loss = now_s if loss_now_s is None else loss_now_s
        kind = msg.get_type()
        self.counts["rx_" + kind] += 1
        self.wake_s = -INF
        if kind == "HEARTBEAT":
            if msg.type == px4.MAV_TYPE_GCS:
                self.last_gcs_loss = loss
                self.dll_fired = False
            return []
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            if not self.targets_me(msg):
                return []
            return commands.handle(self, msg, now_s, loss)
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            return self._setpoint_local(msg, loss)
        if kind == "SET_POSITION_TARGET_GLOBAL_INT":
            return self._setpoint_global(msg, loss)
        if kind == "SET_MODE":
            return services.set_mode_message(self, msg, loss)
        handler = services.HANDLERS.get(kind)
        if handler is None:
            self.counts["ignored"] += 1
            return []
        return handler(self, msg, now_s)

    def _store_setpoint(self, use_vel: bool, vec: np.ndarray, msg, loss: float) -> list:
        mask = int(msg.type_mask)
        yaw = float(msg.yaw) if not mask & 0x400 and math.isfinite(msg.yaw) else None
        self.sp = (use_vel, vec, yaw, mask)
        self.last_sp_loss = loss
        self.counts["setpoints"] += 1
        if self.mode == px4.OFFBOARD:
            self.apply_setpoint()
        else:
            self.counts["ignored_setpoint"] += 1
        return []

    def _velocity(self, msg, body: bool) -> np.ndarray | None:
        mask = int(msg.type_mask)
        pairs = ((8, msg.vx), (16, msg.vy), (32, msg.vz))
        v = [0.0 if mask & bit else float(x) for bit, x in pairs]
        if not all(map(math.isfinite, v)):
            return None
        n, e, d = v
        if body:
            yaw = float(self.a.bodies.yaw_rad[self.i])
            n, e = n * math.cos(yaw) - e * math.sin(yaw), n * math.sin(yaw) + e * math.cos(yaw)
        return np.array([n, e, -d])

    def _setpoint_common(self, msg, loss: float, pos: list[float] | None, body: bool) -> list:
        mask = int(msg.type_mask)
        if pos is not None and (mask & 7) != 7:
            cur = self.a.bodies.target_m[self.i] if self.mode == px4.OFFBOARD else self.pos_m
            for k, bit in enumerate((1, 2, 4)):
                if mask & bit:
                    pos[k] = float(cur[k])
            if all(map(math.isfinite, pos)):
                return self._store_setpoint(False, np.array(pos), msg, loss)
        elif body or (mask & 0x38) != 0x38:  # BODY_NED: position ignored, as PX4
            vel = self._velocity(msg, body)
            if vel is not None:
                return self._store_setpoint(True, vel, msg, loss)
        self.counts["bad_value"] += 1
        return []

    def _setpoint_local(self, msg, loss: float) -> list:
        if not self.targets_me(msg):
            return []
        frame = int(msg.coordinate_frame)
        if frame not in (1, 8):
            self.counts["bad_frame"] += 1
            return []
        o = self.a.local_origin_m[self.i]
        pos = None
        if frame == 1:
            pos = [float(o[0]) + msg.x, float(o[1]) + msg.y, float(o[2]) - msg.z]
        return self._setpoint_common(msg, loss, pos, body=frame == 8)

    def alt_to_up(self, alt: float, frame: int) -> float:
        """Up coordinate (m) of an altitude in MAV_FRAME `frame` (AMSL, relative home, terrain)."""
        if frame in (3, 6):
            return float(self.a.home_m[self.i, 2]) + alt
        if frame in (10, 11):
            return float(self.a.bodies.ground_m[self.i]) + alt
        return alt - self.a.origin.alt_m

    def _setpoint_global(self, msg, loss: float) -> list:
        if not self.targets_me(msg):
            return []
        frame = int(msg.coordinate_frame)
        if frame not in (5, 6, 11):
            self.counts["bad_frame"] += 1
            return []
        lat, lon = msg.lat_int * 1e-7, msg.lon_int * 1e-7
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            self.counts["bad_value"] += 1
            return []
        n, e = latlon_to_ne_scalar(lat, lon, self.a.origin)
        pos = [n, e, self.alt_to_up(float(msg.alt), frame)]
        return self._setpoint_common(msg, loss, pos, body=False)

    # ----- time ------------------------------------------------------------------------------
    def tick(self, now_s: float, loss_now_s: float | None = None) -> list:
        """Mode transitions due at `now_s`; sets `wake_s`, the next time a tick is needed."""
        loss = now_s if loss_now_s is None else loss_now_s
        out: list = []
        self.wake_s = INF
        if self.mode == px4.TAKEOFF:
            self._tick_takeoff(out)
        elif self.mode == px4.LAND or self.rtl_phase == "descend":
            self._tick_landing(now_s, out)
        elif self.mode == px4.RTL:
            self._tick_rtl()
        elif self.mode == px4.OFFBOARD:
            self._tick_offboard(now_s, loss, out)
        if self.touchdown_s < INF and self.armed:
            if now_s >= self.touchdown_s + max(self.params["COM_DISARM_LAND"], 0.0):
                self.set_armed(False)
                out.append(self.statustext("Disarmed by landing"))
            else:
                self.wake_s = min(self.wake_s, self.touchdown_s + self.params["COM_DISARM_LAND"])
        self._tick_datalink(now_s, loss, out)
        return out

    def _tick_takeoff(self, out: list) -> None:
        self.wake_s = -INF
        if abs(self.pos_m[2] - self.a.bodies.target_m[self.i, 2]) < 0.05:
            self.set_mode(px4.HOLD)
            out.append(self.statustext("Takeoff detected"))

    def _tick_landing(self, now_s: float, out: list) -> None:
        self.wake_s = -INF
        if self.height_m < 0.05 and self.touchdown_s == INF and self.armed:
            self.touchdown_s = now_s
            self.a.landed_override[self.i] = px4.LANDED_ON_GROUND
            out.append(self.statustext("Landing detected"))
            if self.params["COM_DISARM_LAND"] < 0:
                self.set_mode(px4.HOLD)

    def _tick_rtl(self) -> None:
        self.wake_s = -INF
        b, i = self.a.bodies, self.i
        if np.linalg.norm(b.pos_m[i] - b.target_m[i]) > 0.05:
            return
        if self.rtl_phase == "climb":
            self.rtl_phase = "return"
            self.set_target(np.array([*self.a.home_m[i, :2], b.pos_m[i, 2]]))
        elif self.rtl_phase == "return":
            self.rtl_phase = "descend"
            self.a.landed_override[i] = px4.LANDED_LANDING
            self.set_target(np.array([*b.pos_m[i, :2], b.ground_m[i] - 1.0]))
            self.apply_speeds()

    def _tick_offboard(self, now_s: float, loss: float, out: list) -> None:
        if not self.armed:
            return  # as PX4: the offboard-loss failsafe only acts on an armed vehicle
        if self.offboard_available(loss):
            self.wake_s = min(self.wake_s, now_s + 0.05)
            return
        self.set_mode(px4.HOLD)
        self.hold_here()
        out.append(self.statustext("Failsafe: offboard signal lost, HOLD", severity=4))

    def _tick_datalink(self, now_s: float, loss: float, out: list) -> None:
        action = int(self.params["NAV_DLL_ACT"])
        if action == 0 or not self.armed or self.last_gcs_loss is None:
            return
        self.wake_s = min(self.wake_s, now_s + 0.5)
        if self.dll_fired or loss - self.last_gcs_loss <= self.params["COM_DL_LOSS_T"]:
            return
        self.dll_fired = True
        out.append(self.statustext("Connection to ground station lost", severity=4))
        if self.height_m > 0.3:
            commands.enter(self, {1: px4.HOLD, 2: px4.RTL, 3: px4.LAND}[action])
