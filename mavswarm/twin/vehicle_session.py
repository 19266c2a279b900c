"""One vehicle's twin as a sans-I/O state machine: messages and `now` in, messages out.

`handle(msg, now)` folds in what the vehicle says (heartbeat, position, reading, acks);
`poll(now)` returns what is due (command sends and retries, setpoint re-streams) and moves the
start-up / landing sequence on. Nothing here touches a socket or the wall clock, so every
timeout is tested by passing `now`.

Start-up, as PX4 wants it (docs/twin.md, "PX4 facts the server relies on"): heartbeat ->
configure streams (SET_MESSAGE_INTERVAL), confirmed by seeing the turned-off streams stop,
and ask for HOME_POSITION -> wait for position, home and health -> wait for the pacer's token
and a fresh heartbeat -> (HOLD first when the vehicle is still in OFFBOARD from an earlier
flight) -> ARM -> NAV_TAKEOFF to this vehicle's altitude layer (AMSL) at once (before PX4's
COM_DISARM_PRFLT) -> stream the setpoint for `lead_s` -> DO_SET_MODE OFFBOARD -> READY.
Landing and the end states: `session_safety`.
Setpoints are SET_POSITION_TARGET_GLOBAL_INT in MAV_FRAME_GLOBAL_INT (5, AMSL = home + layer),
never frame 6 (PX4 v1.16 bug) and never LOCAL_NED (each PX4 has its own local origin).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink2

from mavswarm.geodesy import horizontal_distance_m
from mavswarm.twin.commands import CommandQueue
from mavswarm.twin.session_safety import SafetyMixin
from mavswarm.twin.vehicle_state import (
    ARMED_FLAG,
    CMD_ARM,
    CMD_INTERVAL,
    CMD_REQUEST,
    CMD_SET_MODE,
    CMD_TAKEOFF,
    GPS_HEALTH,
    MODE_FLAGS,
    ON_GROUND,
    POSITION_ONLY_MASK,
    PREARM_HEALTH,
    PX4_HOLD,
    PX4_OFFBOARD,
    SERVER_COMPID,
    SERVER_SYSID,
    Phase,
    Report,
    SessionConfig,
    Telemetry,
)

__all__ = ["Phase", "Report", "SessionConfig", "Telemetry", "VehicleSession",
           "is_autopilot_heartbeat"]


def is_autopilot_heartbeat(m: mavlink2.MAVLink_message, compid: int = 1) -> bool:
    """A HEARTBEAT from the vehicle's autopilot component (what a link learns a sysid from)."""
    return (m.get_type() == "HEARTBEAT" and m.get_srcComponent() == compid
            and m.autopilot != mavlink2.MAV_AUTOPILOT_INVALID)


@dataclass
class VehicleSession(SafetyMixin):
    """Twin of vehicle `index` (MAVLink system `sysid`, autopilot component `compid`)."""

    index: int
    sysid: int
    cfg: SessionConfig
    compid: int = 1
    phase: Phase = Phase.CONNECTING
    tel: Telemetry = field(default_factory=Telemetry)
    lost: bool = False
    ever_heard: bool = False
    last_heartbeat_s: float = -math.inf
    events: list[tuple[float, str]] = field(default_factory=list)
    failure: str = ""
    target: tuple[float, float] | None = None  # lat, lon; altitude is home + layer
    report: Report | None = None
    arrived_boot_ms: int | None = None
    restreams: int = 0
    setpoints_ignored: int = 0
    flown: bool = False  # ARM or NAV_TAKEOFF was commanded (or the vehicle was seen armed)
    may_arm: bool = True  # the start-up pacer's token (`FleetRound` hands them out in waves)
    stale_rounds: int = 0  # consecutive live rounds without a fresh report
    streams_confirmed: bool = False  # the streams turned off were seen to stop
    orders: int = 0  # rounds that gave this vehicle a new setpoint (the radio's accounting)

    def __post_init__(self) -> None:
        self.commands = CommandQueue(self.sysid, self.compid, self.cfg.retry_s, self.cfg.attempts)
        self._round_ref_ms = -1
        self._last_sp_s = -math.inf
        self._phase_s = 0.0
        self._step_tries = 0
        self._waiting = False
        self._mode_bad_since: float | None = None
        self._retry_at: float | None = None
        self._disarm_s = -math.inf
        self._hb_disarmed_s = -math.inf  # last HEARTBEAT that said disarmed
        self._ground_s = -math.inf  # last EXTENDED_SYS_STATE that said on the ground
        self._land_s = math.inf  # when landing started
        self._land_push_s = -math.inf
        self._preflight_ok = False
        self._stream_ref: tuple[float, dict[int, int]] | None = None
        self._stream_resends = 0
        if not self.off_streams:
            self.streams_confirmed = True

    def learn_sysid(self, sysid: int) -> None:
        """Adopt the system id a dedicated link learned from the first autopilot heartbeat."""
        self.sysid = sysid
        self.commands.target_system = sysid

    # ---- inputs -------------------------------------------------------------------------
    def handle(self, msg: mavlink2.MAVLink_message, now: float) -> None:
        """Fold in one message that came from this vehicle."""
        handler = _HANDLERS.get(msg.get_type())
        if handler is not None:
            handler(self, msg, now)

    def _on_heartbeat(self, msg, now: float) -> None:
        if msg.get_srcComponent() != self.compid or msg.autopilot == mavlink2.MAV_AUTOPILOT_INVALID:
            return
        self.last_heartbeat_s = now
        self.tel.armed = bool(msg.base_mode & ARMED_FLAG)
        if self.tel.armed:
            self.flown = True
        else:
            self._hb_disarmed_s = now
        cm = msg.custom_mode
        self.tel.mode = ((cm >> 16) & 0xFF, (cm >> 24) & 0xFF)
        if self.lost:
            self.lost = False
            self.events.append((now, "rejoined"))
            self._recover(now)
        if not self.ever_heard:
            self.ever_heard = True
            self.events.append((now, "connected"))
            self._configure()
            self._enter(Phase.PREFLIGHT, now)

    def _on_position(self, msg, now: float) -> None:
        t = self.tel
        if msg.time_boot_ms + 10_000 < t.pos_boot_ms:  # the vehicle rebooted
            self._round_ref_ms = -1
            t.reading_boot_ms = -1
        elif msg.time_boot_ms < t.pos_boot_ms:  # an older fix overtaken on the wire (jitter)
            return
        t.lat_deg, t.lon_deg = msg.lat * 1e-7, msg.lon * 1e-7
        t.alt_m, t.rel_alt_m = msg.alt * 1e-3, msg.relative_alt * 1e-3
        t.speed_m_s = math.hypot(msg.vx, msg.vy) * 0.01
        t.pos_boot_ms = t.last_boot_ms = msg.time_boot_ms
        t.pos_bytes = len(msg.get_msgbuf())
        if math.isnan(t.home_alt_m):
            t.home_alt_m = t.alt_m - t.rel_alt_m
        if self._waiting and self.arrived_boot_ms is None and self._at_target(msg.time_boot_ms):
            self.arrived_boot_ms = msg.time_boot_ms
            if self.cfg.virtual_sensor:
                self._make_report(None, msg.time_boot_ms, t.pos_bytes)

    def _on_named_float(self, msg, now: float) -> None:
        name = msg.name.decode() if isinstance(msg.name, bytes) else msg.name
        if name != self.cfg.sensor_name:
            return
        self.tel.reading = float(msg.value)
        self.tel.reading_boot_ms = msg.time_boot_ms
        arrived = self.arrived_boot_ms
        if (self._waiting and arrived is not None and msg.time_boot_ms >= arrived
                and not self.cfg.virtual_sensor and math.isfinite(msg.value)):
            self._make_report(float(msg.value), msg.time_boot_ms, len(msg.get_msgbuf()))

    def _on_ack(self, msg, now: float) -> None:
        if msg.target_system not in (0, SERVER_SYSID) or msg.target_component not in (
                0, SERVER_COMPID):
            return  # the answer to another client's command (a GCS through the bridge)
        self.commands.on_ack(msg, now)

    def _on_home(self, msg, now: float) -> None:
        self.tel.home_alt_m = msg.altitude * 1e-3

    def _on_ext_state(self, msg, now: float) -> None:
        self.tel.landed_state = msg.landed_state
        if msg.landed_state == ON_GROUND:
            self._ground_s = now

    def _on_sys_status(self, msg, now: float) -> None:
        self.tel.health = msg.onboard_control_sensors_health
        self.tel.present = msg.onboard_control_sensors_present

    # ---- round interface ----------------------------------------------------------------
    @property
    def ready(self) -> bool:
        """Live, in offboard and taking part in rounds."""
        return self.phase is Phase.READY and not self.lost

    def begin_round(self, target: tuple[float, float] | None,
                    now: float) -> mavlink2.MAVLink_message | None:
        """Start a round: a new target (lat, lon) or None to hold; returns the setpoint to send.

        The round's report is the first reading taken after the vehicle reports a position
        within tolerance of its target at a settled (hover) speed, newer than anything seen
        before this call; the first position inside the tolerance while still flying in would
        leave every move short and bias the swarm slow.
        """
        if target is not None:
            self.target = target
        self._round_ref_ms = self.tel.last_boot_ms
        self.arrived_boot_ms = None
        self.report = None
        self._waiting = True
        if target is None or self.target is None:
            return None
        self.orders += 1
        return self._setpoint(now)

    def _make_report(self, reading: float | None, boot_ms: int, nbytes: int) -> None:
        t = self.tel
        self.report = Report(t.lat_deg, t.lon_deg, t.alt_m, reading, boot_ms, nbytes)
        self._waiting = False

    def _at_target(self, boot_ms: int) -> bool:
        t = self.tel
        return self.reaches_target(t.lat_deg, t.lon_deg, t.alt_m, t.speed_m_s, boot_ms)

    def reaches_target(self, lat: float, lon: float, alt_m: float, speed_m_s: float,
                       boot_ms: int) -> bool:
        """Whether a fix (position, speed, boot time) counts as this round's arrival."""
        if self.target is None or boot_ms <= self._round_ref_ms:
            return False
        d = horizontal_distance_m(lat, lon, self.target[0], self.target[1])
        dz = abs(alt_m - (self.tel.home_alt_m + self.cfg.layer_alt_m))
        return (d <= self.cfg.arrival_tolerance_m and dz <= max(1.0, self.cfg.arrival_tolerance_m)
                and speed_m_s <= self.cfg.settle_speed_m_s)

    @property
    def awaiting_report(self) -> bool:
        """A round is open and its report has not come yet."""
        return self._waiting

    def _setpoint(self, now: float) -> mavlink2.MAVLink_message:
        self._last_sp_s = now
        lat, lon = self.target
        alt = self.tel.home_alt_m + self.cfg.layer_alt_m
        return mavlink2.MAVLink_set_position_target_global_int_message(
            0, self.sysid, self.compid, mavlink2.MAV_FRAME_GLOBAL_INT, POSITION_ONLY_MASK,
            int(round(lat * 1e7)), int(round(lon * 1e7)), float(alt),
            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        )

    # ---- outputs ------------------------------------------------------------------------
    def poll(self, now: float) -> list[mavlink2.MAVLink_message]:
        """Messages due at `now`; also runs the heartbeat watchdog and the phase sequence."""
        silent_s = now - self.last_heartbeat_s
        if self.ever_heard and not self.lost and silent_s > self.cfg.heartbeat_timeout_s:
            self.lost = True
            self.events.append((now, "lost"))
        if not self.lost:
            step = _STEPS.get(self.phase)
            if step is not None:
                step(self, now)
        out = self.commands.poll(now)
        if (self.target is not None and self.phase in _STREAM_PHASES
                and now - self._last_sp_s >= 1.0 / self.cfg.setpoint_rate_hz):
            self.restreams += 1
            out.append(self._setpoint(now))
        return out

    # ---- sequence -----------------------------------------------------------------------
    def _enter(self, phase: Phase, now: float) -> None:
        self.phase = phase
        self._phase_s = now
        self._step_tries = 0

    def _fail(self, reason: str, now: float) -> None:
        """Out of the mission for `reason`; a vehicle that flew is landed at once."""
        self.failure = reason
        self.events.append((now, f"failed: {reason}"))
        self.commands.clear()
        self._enter(Phase.FAILED, now)
        if self.must_land:
            self.start_landing(now)

    def give_up(self, reason: str, now: float) -> None:
        """The server stops waiting for this vehicle (start-up timed out, never answered)."""
        if self.phase not in (Phase.FAILED, Phase.LANDING, Phase.DONE):
            self._fail(reason, now)

    def _configure(self) -> None:
        for msg_id, rate_hz in self.cfg.streams:
            interval_us = 1e6 / rate_hz if rate_hz > 0 else -1
            self.commands.push(CMD_INTERVAL, (msg_id, interval_us), label=f"interval {msg_id}")
        self.commands.push(CMD_REQUEST, (mavlink2.MAVLINK_MSG_ID_HOME_POSITION,), label="home")

    def _preflight_ready(self) -> bool:
        t = self.tel
        if not self.streams_confirmed:
            return False
        if t.pos_boot_ms < 0 or math.isnan(t.home_alt_m):
            return False
        if t.health is None:
            return True
        need = GPS_HEALTH | (PREARM_HEALTH if (t.present or 0) & PREARM_HEALTH else 0)
        return (t.health & need) == need

    def _step_preflight(self, now: float) -> None:
        if self.commands.busy:
            return
        if not self._preflight_ok:
            if self._preflight_ready():
                self._preflight_ok = True
            elif now - self._phase_s > self.cfg.preflight_timeout_s:
                self._fail("preflight: no position/home/health", now)
                return
        # arm only with a start-up token (the pacer's wave) and right after a heartbeat, so
        # that the take-off can follow before PX4's COM_DISARM_PRFLT (10 s) disarms it
        if (self._preflight_ok and self.may_arm
                and now - self.last_heartbeat_s <= self.cfg.arm_heartbeat_s):
            self._enter(Phase.ARMING, now)
            if self.tel.mode == PX4_OFFBOARD:  # PX4 stays in OFFBOARD after an auto-disarm
                self.commands.push(CMD_SET_MODE, (MODE_FLAGS, *PX4_HOLD), label="hold")
            self._push_arm()

    def _step_arming(self, now: float) -> None:
        if self._retry_at is not None and now >= self._retry_at and not self.commands.busy:
            self._retry_at = None
            self._push_arm()

    def _push_arm(self) -> None:
        self.flown = True
        self.commands.push(CMD_ARM, (1,), self._arm_done, label="arm")

    def _arm_done(self, result: str, now: float) -> None:
        # a lost ACK of an arm PX4 executed: the heartbeat says armed, take off at once
        if result == "ACCEPTED" or (result == "TIMEOUT" and self.tel.armed):
            self.commands.push(CMD_REQUEST, (mavlink2.MAVLINK_MSG_ID_HOME_POSITION,), label="home")
            alt = self.tel.home_alt_m + self.cfg.layer_alt_m
            nan = math.nan
            self.commands.push(CMD_TAKEOFF, (nan, nan, nan, nan, nan, nan, alt),
                               self._takeoff_done, label="takeoff")
        else:
            self._retry_step("arm", result, now)

    def _takeoff_done(self, result: str, now: float) -> None:
        climbing = self.tel.landed_state in (mavlink2.MAV_LANDED_STATE_IN_AIR,
                                             mavlink2.MAV_LANDED_STATE_TAKEOFF)
        if result == "ACCEPTED" or (result == "TIMEOUT" and climbing):  # a late or lost ACK
            self._enter(Phase.CLIMBING, now)
        else:
            self._retry_step("takeoff", result, now)

    def _retry_step(self, what: str, result: str, now: float) -> None:
        """A rejected arm/take-off: report it with its MAV_RESULT and try again a few times."""
        self.events.append((now, f"{what} rejected: {result}"))
        self._step_tries += 1
        if self._step_tries >= self.cfg.step_attempts:
            self._fail(f"{what}: {result}", now)
        else:  # back off: 1, 2, 3, ... lead times
            self._retry_at = now + self.cfg.lead_s * self._step_tries

    def _step_climbing(self, now: float) -> None:
        if self.tel.rel_alt_m >= self.cfg.layer_alt_m - max(1.0, self.cfg.arrival_tolerance_m):
            self.target = (self.tel.lat_deg, self.tel.lon_deg)
            self._enter(Phase.STREAMING, now)
        elif now - self._phase_s > self.cfg.climb_timeout_s:
            self._fail("take-off: layer altitude not reached", now)

    def _step_streaming(self, now: float) -> None:
        if self.commands.busy:
            return
        if self.tel.mode == PX4_OFFBOARD:
            self._enter(Phase.READY, now)
            self.events.append((now, "offboard"))
        elif now - self._phase_s >= self.cfg.lead_s:
            self._phase_s = now
            self._step_tries += 1
            if self._step_tries > self.cfg.step_attempts:
                self._fail("offboard: not entered", now)
                return
            self.commands.push(CMD_SET_MODE, (MODE_FLAGS | ARMED_FLAG, *PX4_OFFBOARD),
                               label="offboard")

    def _step_ready(self, now: float) -> None:
        """Back into OFFBOARD when a failsafe took the vehicle out of it while streaming."""
        if self.tel.mode == PX4_OFFBOARD:
            self._mode_bad_since = None
            return
        if self._mode_bad_since is None:
            self._mode_bad_since = now
        elif now - self._mode_bad_since > 2 * self.cfg.lead_s and not self.commands.busy:
            self._mode_bad_since = now
            self.events.append((now, "offboard re-entered"))
            self.commands.push(CMD_SET_MODE, (MODE_FLAGS | ARMED_FLAG, *PX4_OFFBOARD),
                               label="offboard")

    def _recover(self, now: float) -> None:
        """After a rejoin: go on in offboard if still flying, else start over from preflight."""
        if self.phase in (Phase.LANDING, Phase.DONE, Phase.FAILED, Phase.CONNECTING):
            return
        if self.phase is Phase.READY and self.tel.armed:
            self._mode_bad_since = None
            return
        self.commands.clear()
        self._preflight_ok = False
        self._enter(Phase.PREFLIGHT, now)


_HANDLERS = {
    "HEARTBEAT": VehicleSession._on_heartbeat,
    "GLOBAL_POSITION_INT": VehicleSession._on_position,
    "NAMED_VALUE_FLOAT": VehicleSession._on_named_float,
    "COMMAND_ACK": VehicleSession._on_ack,
    "HOME_POSITION": VehicleSession._on_home,
    "EXTENDED_SYS_STATE": VehicleSession._on_ext_state,
    "SYS_STATUS": VehicleSession._on_sys_status,
}
# message ids the sessions read; the ingest path counts every other frame from its header
TWIN_DECODES = frozenset(mavlink2.mavlink_map[name_id].id for name_id in (
    mavlink2.MAVLINK_MSG_ID_HEARTBEAT, mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    mavlink2.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT, mavlink2.MAVLINK_MSG_ID_COMMAND_ACK,
    mavlink2.MAVLINK_MSG_ID_HOME_POSITION, mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    mavlink2.MAVLINK_MSG_ID_SYS_STATUS))
_STEPS = {
    Phase.PREFLIGHT: VehicleSession._step_preflight,
    Phase.ARMING: VehicleSession._step_arming,
    Phase.CLIMBING: VehicleSession._step_climbing,
    Phase.STREAMING: VehicleSession._step_streaming,
    Phase.READY: VehicleSession._step_ready,
    Phase.LANDING: VehicleSession._step_landing,
}
_STREAM_PHASES = (Phase.STREAMING, Phase.READY)
