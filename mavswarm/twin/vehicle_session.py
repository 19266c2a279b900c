"""One vehicle's twin as a sans-I/O state machine: messages and `now` in, messages out.

`handle(msg, now)` folds in what the vehicle says (heartbeat, position, reading, acks);
`poll(now)` returns what is due (command sends and retries, setpoint re-streams) and moves the
start-up / landing sequence on. Nothing here touches a socket or the wall clock, so every
timeout is tested by passing `now`.

One state machine for every autopilot: the first autopilot HEARTBEAT picks the vehicle's
table (`mavswarm.autopilots.detect`: PX4 or ArduPilot, so both can fly in one mission) and the
table says where the sequences differ. Start-up (docs/twin.md, "PX4 facts" / "ArduPilot
facts"): heartbeat -> configure streams (SET_MESSAGE_INTERVAL; on PX4 confirmed by seeing the
turned-off streams stop, on ArduPilot only the wanted streams are asked for, nothing else
flows), ask for HOME_POSITION, set the table's failsafe parameters (ArduPilot: SYSID_MYGCS,
FS_GCS_ENABLE = 5 land, each confirmed by its PARAM_VALUE) -> wait for position, home and
health (ArduPilot: SYS_STATUS pre-arm bit, ~41 s after connect) -> wait for the pacer's token
and a fresh heartbeat -> (PX4: HOLD first when still in OFFBOARD from an earlier flight;
ArduPilot: GUIDED first) -> ARM -> NAV_TAKEOFF to this vehicle's altitude layer at once (PX4:
AMSL, before COM_DISARM_PRFLT; ArduPilot: metres above home, before DISARM_DELAY) -> PX4:
stream the setpoint for `lead_s` -> DO_SET_MODE OFFBOARD; ArduPilot: already in GUIDED ->
READY. Landing and the end states: `session_safety`.
Setpoints are SET_POSITION_TARGET_GLOBAL_INT in MAV_FRAME_GLOBAL_INT (5, AMSL = home + layer),
never frame 6 (PX4 v1.16 bug) and never LOCAL_NED (each PX4 has its own local origin). PX4
needs them re-streamed (`setpoint_rate_hz`); ArduPilot holds the last one indefinitely, so a
round costs one setpoint frame per moved vehicle and nothing is re-streamed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink2

from mavswarm.autopilots import PX4, Autopilot, detect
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
    ON_GROUND,
    POSITION_ONLY_MASK,
    PREARM_HEALTH,
    SERVER_COMPID,
    SERVER_SYSID,
    Phase,
    Report,
    SessionConfig,
    Telemetry,
)

__all__ = ["Phase", "Report", "SessionConfig", "Telemetry", "VehicleSession",
           "is_autopilot_heartbeat"]
# a vehicle lost before it flew is waited for this long (beyond the heartbeat timeout) to
# rejoin before start-up gives up on it: a stall of the link or of the vehicle is not a loss
LOST_STARTUP_GRACE_S = 10.0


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
    ap: Autopilot = PX4  # the autopilot's table, from its first HEARTBEAT
    orders: int = 0  # rounds that gave this vehicle a new setpoint (the radio's accounting)
    position_s: float = -math.inf  # server time of the last GLOBAL_POSITION_INT taken in
    reports_made: int = 0  # reports taken so far (the radio's accounting: which frame made one)

    def __post_init__(self) -> None:
        self.commands = CommandQueue(self.sysid, self.compid, self.cfg.retry_s, self.cfg.attempts)
        self._round_ref_ms = -1
        self._last_sp_s = -math.inf
        self._resend_target = False  # the flight mode came back (no re-stream): send the target
        self._phase_s = 0.0
        self._step_tries = 0
        self._waiting = False
        self._mode_bad_since: float | None = None
        self._disarmed_since: float | None = None
        self._retry_at: float | None = None
        self._disarm_s = -math.inf
        self._hb_disarmed_s = -math.inf  # last HEARTBEAT that said disarmed
        self._ground_s = -math.inf  # last EXTENDED_SYS_STATE that said on the ground
        self._land_s = math.inf  # when landing started
        self._down_s: float | None = None  # when confirmed landed and disarmed (a latch)
        self._land_push_s = -math.inf
        self._preflight_ok = False
        self._home_seen = False
        self._stream_ref: tuple[float, dict[int, int]] | None = None
        self._stream_resends = 0
        self._params: dict[str, tuple[float, int, float, int]] = {}  # name: value, type, sent, n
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
            self.note_armed_after_down(now)
        else:
            self._hb_disarmed_s = now
        cm = msg.custom_mode
        self.tel.mode = self.ap.split_mode(cm)
        if self.lost:
            self.lost = False
            self.events.append((now, "rejoined"))
            self._recover(now)
        if not self.ever_heard:
            self.ever_heard = True
            self.ap = detect(msg.autopilot)
            self.tel.mode = self.ap.split_mode(cm)
            self.events.append((now, f"connected ({self.ap.name})"))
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
        self.position_s = now
        t.pos_bytes = len(msg.get_msgbuf())
        if not self._home_seen:  # until HOME_POSITION says: ArduPilot sends zeros before
            t.home_alt_m = t.alt_m - t.rel_alt_m  # its GPS fix, so keep this up to date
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
        self._home_seen = True

    def _on_ext_state(self, msg, now: float) -> None:
        self.tel.landed_state = msg.landed_state
        if msg.landed_state == ON_GROUND:
            self._ground_s = now

    def _on_sys_status(self, msg, now: float) -> None:
        self.tel.health = msg.onboard_control_sensors_health
        self.tel.present = msg.onboard_control_sensors_present

    def _on_param_value(self, msg, now: float) -> None:
        name = msg.param_id.decode() if isinstance(msg.param_id, bytes) else msg.param_id
        want = self._params.get(name)
        if want is None:
            return
        value = self.ap.decode_param(float(msg.param_value), int(msg.param_type))
        if abs(value - want[0]) < 1e-3:
            del self._params[name]
            self.events.append((now, f"param {name} = {value:g} confirmed"))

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
        self.reports_made += 1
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

    def waits_for_telemetry(self, now: float, quiet_s: float) -> bool:
        """Whether this twin waits for telemetry that only the vehicle's passing time brings
        (in preflight without a fix, climbing to its layer, landing) and heard no position
        for `quiet_s`: a client-coupled lockstep's time stands still between rounds, so a lost
        last fix would otherwise never be followed by another."""
        if self.lost or now - self.position_s < quiet_s:
            return False
        if self.phase is Phase.PREFLIGHT:
            return self.tel.pos_boot_ms < 0
        if self.phase is Phase.LANDING:
            return not self.confirmed_down
        return self.phase is Phase.CLIMBING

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
        if (self.lost and not self.flown and self.phase in (Phase.CONNECTING, Phase.PREFLIGHT)
                and silent_s > self.cfg.heartbeat_timeout_s + LOST_STARTUP_GRACE_S):
            self._fail(f"lost before arming (silent {silent_s:.0f} s)", now)
        if not self.lost:
            step = _STEPS.get(self.phase)
            if step is not None:
                step(self, now)
        out = self.commands.poll(now)
        if self._resend_target and self.target is not None and self.phase in _STREAM_PHASES:
            self._resend_target = False
            self.restreams += 1
            out.append(self._setpoint(now))
        if self._params and not self.lost:
            out.extend(self._param_sets(now))
        if (self.target is not None and self.phase in _STREAM_PHASES
                and self.ap.restream_setpoints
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

    def _cmd(self, command: int, params: tuple[float, ...] = (), on_done=None,
             label: str = "") -> None:
        """Queue a COMMAND_LONG, unused params filled as this autopilot wants them."""
        self.commands.push(command, self.ap.pad(params), on_done, label=label)

    def _set_mode(self, mode, label: str, on_done=None, armed: bool = False) -> None:
        params = self.ap.set_mode_params(mode, ARMED_FLAG if armed else 0)
        self._cmd(CMD_SET_MODE, params, on_done, label=label)

    def _configure(self) -> None:
        """Stream plan, HOME_POSITION request, failsafe parameters (from the table)."""
        for msg_id, rate_hz in self.cfg.streams:
            if rate_hz <= 0 and not self.ap.streams_by_default:
                continue  # nothing flows unasked: there is nothing to turn off
            interval_us = 1e6 / rate_hz if rate_hz > 0 else -1
            self._cmd(CMD_INTERVAL, (msg_id, interval_us), label=f"interval {msg_id}")
        self._cmd(CMD_REQUEST, (mavlink2.MAVLINK_MSG_ID_HOME_POSITION,), label="home")
        self.streams_confirmed = not self.watched_streams
        self._stream_ref, self._stream_resends = None, 0  # judged from now on
        for name, value, ptype in self.ap.failsafe_params:
            self._params[name] = (value, ptype, -math.inf, 0)

    def _param_sets(self, now: float) -> list[mavlink2.MAVLink_message]:
        """PARAM_SET for each failsafe parameter not yet confirmed, re-sent every
        `param_retry_s`; after `attempts` sends the start-up fails (no flight without it)."""
        out = []
        for name, (value, ptype, sent_s, n) in list(self._params.items()):
            if now - sent_s < self.cfg.param_retry_s:
                continue
            if n >= self.cfg.attempts:
                self._params.clear()
                if self.phase in (Phase.PREFLIGHT, Phase.CONNECTING):
                    self._fail(f"failsafe: {name} = {value:g} not confirmed", now)
                return out
            self._params[name] = (value, ptype, now, n + 1)
            out.append(mavlink2.MAVLink_param_set_message(
                self.sysid, self.compid, name.encode(), self.ap.encode_param(value, ptype),
                ptype))
        return out

    def _preflight_ready(self) -> bool:
        t = self.tel
        if not self.streams_confirmed or self._params:
            return False
        if t.pos_boot_ms < 0 or math.isnan(t.home_alt_m):
            return False
        if t.health is None:  # PX4 streams SYS_STATUS unasked; ArduPilot must report it
            return self.ap.streams_by_default
        need = GPS_HEALTH | (PREARM_HEALTH if (t.present or 0) & PREARM_HEALTH else 0)
        return (t.health & need) == need

    def _step_preflight(self, now: float) -> None:
        if self.commands.busy:
            return
        if not self._preflight_ok:
            if self._preflight_ready():
                self._preflight_ok = True
            elif now - self._phase_s > max(self.cfg.preflight_timeout_s,
                                           self.ap.ready_timeout_s):
                self._fail("preflight: no position/home/health", now)
                return
        # arm only with a start-up token (the pacer's wave) and right after a heartbeat, so
        # that the take-off can follow before PX4's COM_DISARM_PRFLT (10 s) disarms it
        if (self._preflight_ok and self.may_arm
                and now - self.last_heartbeat_s <= self.cfg.arm_heartbeat_s):
            self._enter(Phase.ARMING, now)
            if self.ap.arm_in is None and self.tel.mode == self.ap.flight:
                self._set_mode(self.ap.hold, "hold")  # PX4 stays in OFFBOARD after a disarm
            self._push_arm()

    def _step_arming(self, now: float) -> None:
        if self._retry_at is not None and now >= self._retry_at and not self.commands.busy:
            self._retry_at = None
            self._push_arm()

    def _push_arm(self) -> None:
        if self.ap.arm_in is not None and self.tel.mode != self.ap.arm_in:
            self._set_mode(self.ap.arm_in, self.ap.mode_name(self.ap.arm_in).lower(),
                           self._arm_mode_done)
            return
        self.flown = True
        self._cmd(CMD_ARM, (1,), self._arm_done, label="arm")

    def _arm_mode_done(self, result: str, now: float) -> None:
        if result == "ACCEPTED" or (result == "TIMEOUT" and self.tel.mode == self.ap.arm_in):
            self.tel.mode = self.ap.arm_in  # the heartbeat confirms it; arm at once
            self._push_arm()
        else:
            self._retry_step("mode", result, now)

    def _arm_done(self, result: str, now: float) -> None:
        # a lost ACK of an arm PX4 executed: the heartbeat says armed, take off at once
        if result == "ACCEPTED" or (result == "TIMEOUT" and self.tel.armed):
            self._cmd(CMD_REQUEST, (mavlink2.MAVLINK_MSG_ID_HOME_POSITION,), label="home")
            p7 = self.ap.takeoff_p7(self.tel.home_alt_m, self.cfg.layer_alt_m)
            self._cmd(CMD_TAKEOFF, (self.ap.command_pad,) * 6 + (p7,), self._takeoff_done,
                      label="takeoff")
        else:
            self._retry_step("arm", result, now)

    def _takeoff_done(self, result: str, now: float) -> None:
        climbing = self.tel.landed_state in (mavlink2.MAV_LANDED_STATE_IN_AIR,
                                             mavlink2.MAV_LANDED_STATE_TAKEOFF) or (
            self.tel.armed and self.tel.rel_alt_m > 0.5)
        # a late or lost ACK; or (ArduPilot) FAILED for a resend the vehicle already flies
        if result == "ACCEPTED" or (result in ("TIMEOUT", "FAILED") and climbing):
            self._enter(Phase.CLIMBING, now)
        else:
            self._retry_step("takeoff", result, now)

    def _retry_step(self, what: str, result: str, now: float) -> None:
        """A rejected arm/take-off: report it with its MAV_RESULT and try again a few times."""
        self.events.append((now, f"{what} rejected: {result}"))
        self._step_tries += 1
        if self._step_tries >= max(self.cfg.step_attempts, self.ap.arm_attempts):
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
        flight = self.ap.flight
        if self.tel.mode == flight:
            self._enter(Phase.READY, now)
            self.events.append((now, self.ap.mode_name(flight).lower()))
        elif now - self._phase_s >= (self._stream_lead_s if self.ap.restream_setpoints else 0.0):
            self._phase_s = now
            self._step_tries += 1
            if self._step_tries > self.cfg.step_attempts:
                self._fail(f"{self.ap.mode_name(flight).lower()}: not entered", now)
                return
            self._set_mode(flight, self.ap.mode_name(flight).lower(), armed=True)

    @property
    def _stream_lead_s(self) -> float:
        lead = self.cfg.stream_lead_s
        return self.cfg.lead_s if lead is None else lead

    def _step_ready(self, now: float) -> None:
        """Back into the flight mode (OFFBOARD / GUIDED) when a failsafe took the vehicle out
        of it while flying the rounds; a vehicle that disarmed (a failsafe landed it, e.g.
        ArduPilot's GCS failsafe while this server stalled) is out of the mission."""
        if self.tel.armed:
            self._disarmed_since = None
        elif self._disarmed_since is None:
            self._disarmed_since = now
        elif now - self._disarmed_since > self.cfg.lead_s:
            self._fail(f"disarmed in {self.ap.mode_name(self.tel.mode)} (failsafe)", now)
            return
        if self.tel.mode == self.ap.flight:
            if self._mode_bad_since is not None and not self.ap.restream_setpoints:
                self._resend_target = True  # GUIDED re-entered holds where it is: aim again
            self._mode_bad_since = None
            return
        if self._mode_bad_since is None:
            self._mode_bad_since = now
        elif now - self._mode_bad_since > 2 * self.cfg.lead_s and not self.commands.busy:
            self._mode_bad_since = now
            name = self.ap.mode_name(self.ap.flight).lower()
            self.events.append((now, f"{name} re-entered"))
            self._set_mode(self.ap.flight, name, armed=True)

    def link_reconnected(self, now: float) -> None:
        """The stream link connected again: the autopilot may have restarted, forgetting the
        streams and parameters it was asked for (ArduPilot then sends HEARTBEAT only), so ask
        again; the heartbeat's rejoin decides the rest (`_recover`)."""
        if self.ever_heard and self.phase is not Phase.DONE:
            self._configure()
            self._resend_target = True

    def _recover(self, now: float) -> None:
        """After a rejoin: go on in offboard if still flying, else start over from preflight."""
        if self.phase in (Phase.LANDING, Phase.DONE, Phase.FAILED, Phase.CONNECTING):
            return
        if self.phase is Phase.READY and self.tel.armed:
            self._mode_bad_since = None
            return
        self.commands.clear()
        self._preflight_ok = False
        # readiness from fresh SYS_STATUS only: what came before the rejoin may be from before
        # a restart (a restarted ArduCopter refused to arm for 40 s while the old bits said go)
        self.tel.health = self.tel.present = None
        # a restarted autopilot forgot its streams and failsafe; the clear above dropped any
        # request still in flight: ask again
        self._configure()
        self._enter(Phase.PREFLIGHT, now)


_HANDLERS = {
    "HEARTBEAT": VehicleSession._on_heartbeat,
    "GLOBAL_POSITION_INT": VehicleSession._on_position,
    "NAMED_VALUE_FLOAT": VehicleSession._on_named_float,
    "COMMAND_ACK": VehicleSession._on_ack,
    "HOME_POSITION": VehicleSession._on_home,
    "EXTENDED_SYS_STATE": VehicleSession._on_ext_state,
    "SYS_STATUS": VehicleSession._on_sys_status,
    "PARAM_VALUE": VehicleSession._on_param_value,
}
# message ids the sessions read; the ingest path counts every other frame from its header
TWIN_DECODES = frozenset(mavlink2.mavlink_map[name_id].id for name_id in (
    mavlink2.MAVLINK_MSG_ID_HEARTBEAT, mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    mavlink2.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT, mavlink2.MAVLINK_MSG_ID_COMMAND_ACK,
    mavlink2.MAVLINK_MSG_ID_HOME_POSITION, mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    mavlink2.MAVLINK_MSG_ID_SYS_STATUS, mavlink2.MAVLINK_MSG_ID_PARAM_VALUE))
_STEPS = {
    Phase.PREFLIGHT: VehicleSession._step_preflight,
    Phase.ARMING: VehicleSession._step_arming,
    Phase.CLIMBING: VehicleSession._step_climbing,
    Phase.STREAMING: VehicleSession._step_streaming,
    Phase.READY: VehicleSession._step_ready,
    Phase.LANDING: VehicleSession._step_landing,
}
_STREAM_PHASES = (Phase.STREAMING, Phase.READY)
