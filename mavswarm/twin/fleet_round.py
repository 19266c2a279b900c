"""The live round of the whole fleet as one sans-I/O state machine: messages and `now` in,
messages out, a frozen snapshot for the core.

    fr = FleetRound(sessions, RoundSpec.from_mission(mission))
    fr.handle(i, msg, now)            # a decoded message from vehicle i
    fr.poll(now) -> [(i, msg), ...]   # what is due: retries, re-streams, GCS heartbeats
    fr.begin_round(targets, move, now) -> [(i, setpoint), ...]
    fr.round_done(now) -> bool        # every awaited vehicle reported, or the round timed out
    fr.end_round(now) -> FleetSnapshot

Nothing here reads a clock or touches a socket: the server passes its own clock (wall time)
and moves the messages, and tests drive it on a fake clock in memory. What lives here, once:
the round barrier (who is awaited, the round timeout as a deadline, the stale-vehicle rule),
the sensor choice (a virtual sensor computed from the position, or the vehicle's reading) and
the concentration-to-distance step, sysid learning of a dedicated link, the start-up pacer
(arming tokens in waves), the GCS heartbeat, the stream-plan confirmation and the stall rule.

Stale-vehicle rule: a live vehicle that misses `STALE_SKIP_ROUNDS` rounds in a row (it
heartbeats but its sensor or position stream failed) is no longer awaited: it holds, is
reported `skipped`, and is awaited again as soon as it reports; one bad sensor cannot slow the
swarm to `round_timeout_s` per round.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from mavswarm.core.plume import Plume, distance_from_concentration
from mavswarm.core.rng import BatchRng
from mavswarm.core.world import sense
from mavswarm.geodesy import Origin, geodetic_to_xy, mission_origin, xy_to_geodetic
from mavswarm.twin.vehicle_session import Phase, VehicleSession, is_autopilot_heartbeat

GCS_HEARTBEAT_PERIOD_S = 1.0
STALL_S = 1.0  # a poll gap longer than this is the server's own stall, not a vehicle's silence
STALE_SKIP_ROUNDS = 3
STREAM_CHECK_S = 0.25
Outgoing = list[tuple[int, mavlink2.MAVLink_message]]
StreamCounts = Callable[[int, tuple[int, ...]], dict[int, int]]


@dataclass(frozen=True)
class RoundSpec:
    """What the fleet round needs of the mission: frame, sensor, round timeout, pacing."""

    origin: Origin
    spill_m: tuple[float, float]
    virtual_sensor: bool
    sigma_m: float
    plume: Plume
    round_timeout_s: float
    seed: int
    startup_wave: int = 0

    @classmethod
    def from_mission(cls, mission, startup_wave: int = 0) -> RoundSpec:
        """The spec of a parsed `Mission`."""
        o = mission.origin
        return cls(mission_origin(o.lat_deg, o.lon_deg, o.alt_m), tuple(mission.spill_m),
                   mission.sensor.source == "virtual", mission.sensor.sigma_m,
                   mission.sensor.plume, mission.flight.round_timeout_s, mission.seed,
                   startup_wave)


@dataclass(frozen=True)
class FleetSnapshot:
    """One round's view for the core, runs = 1: pos_m (1,N,2) mission frame, d_hat_m (1,N),
    present (1,N) fresh report this round, live (1,N) in the rounds, lost (1,N), skipped (N,)
    no longer awaited, report_bytes of the fresh reports, timed_out (the round's deadline
    ended it), and alt_m (N,) AMSL."""

    pos_m: np.ndarray
    d_hat_m: np.ndarray
    present: np.ndarray
    live: np.ndarray
    lost: np.ndarray
    skipped: np.ndarray
    report_bytes: int
    timed_out: bool
    alt_m: np.ndarray

    @property
    def stale(self) -> np.ndarray:
        """(1,N) live vehicles without a fresh report this round."""
        return self.live & ~self.present


class FleetRound:
    """The fleet's sessions and its round barrier (see module docstring)."""

    def __init__(self, sessions: list[VehicleSession], spec: RoundSpec,
                 stream_counts: StreamCounts | None = None) -> None:
        self.sessions = sessions
        self.spec = spec
        self.stream_counts = stream_counts
        if spec.startup_wave > 0:
            for s in sessions:
                s.may_arm = False
        n = len(sessions)
        # the virtual sensor is the world model, seeded apart from the decision streams
        self._sensor_rng = BatchRng(spec.seed + 7919, 1)
        self._last_pos = np.zeros((1, n, 2))
        self._last_d = np.full((1, n), np.inf)
        self._awaited: set[int] = set()
        self._deadline = math.inf
        self.in_round = False
        self.timed_out = False
        self._last_gcs_hb = -math.inf
        self._last_stream_check = -math.inf
        self._last_poll: float | None = None
        self.stalls_s = 0.0  # time the server itself was stalled (not the vehicles' fault)
        self.session_errors = 0
        self.session_error = ""
        self._gcs_hb = mavlink2.MAVLink_heartbeat_message(
            mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0,
            mavlink2.MAV_STATE_ACTIVE, 3)

    # ---- inputs -------------------------------------------------------------------------
    def handle(self, index: int, msg: mavlink2.MAVLink_message, now: float) -> None:
        """Fold in one decoded message from vehicle `index`."""
        s = self.sessions[index]
        if not s.sysid and is_autopilot_heartbeat(msg, s.compid):
            s.learn_sysid(msg.get_srcSystem())  # a dedicated link that did not know it
        s.handle(msg, now)
        if index in self._awaited and s.report is not None:
            self._awaited.discard(index)

    def note_gcs(self, msg: mavlink2.MAVLink_message, now: float) -> None:
        """A GCS frame on its way to the vehicles: sessions note what it overrides."""
        target = getattr(msg, "target_system", 0)
        for s in self.sessions:
            if target == 0 or s.sysid == target:
                s.note_gcs(msg, now)

    # ---- outputs ------------------------------------------------------------------------
    def poll(self, now: float) -> Outgoing:
        """Everything due at `now`: command retries, setpoint re-streams, the GCS heartbeat to
        every vehicle (1 Hz), the start-up pacer, the stream-plan checks, the watchdogs."""
        if self._last_poll is not None and now - self._last_poll > STALL_S:
            # the server got no CPU for a while: its vehicles' heartbeats are still queued in
            # the sockets, so that time does not count towards their heartbeat timeout
            gap = now - self._last_poll
            self.stalls_s += gap
            for s in self.sessions:
                s.last_heartbeat_s += gap
        self._last_poll = now
        self._pace_startup()
        out: Outgoing = []
        for s in self.sessions:
            try:
                msgs = s.poll(now)
            except Exception as exc:  # one session's bug must not stop the others' landing
                self.session_errors += 1
                self.session_error = f"vehicle {s.index}: {type(exc).__name__}: {exc}"
                continue
            out.extend((s.index, m) for m in msgs)
        if now - self._last_gcs_hb >= GCS_HEARTBEAT_PERIOD_S:
            self._last_gcs_hb = now
            out.extend((s.index, self._gcs_hb) for s in self.sessions)
        if now - self._last_stream_check >= STREAM_CHECK_S:
            self._last_stream_check = now
            self._check_streams(now)
        if self._awaited:
            self._awaited = {i for i in self._awaited if self.sessions[i].ready}
        return out

    def _pace_startup(self) -> None:
        """Arming tokens in waves: while fewer than `startup_wave` vehicles are between ARM
        and OFFBOARD, the next waiting vehicles (in index order) may arm."""
        wave = self.spec.startup_wave
        if wave <= 0:
            return
        busy = sum(1 for s in self.sessions if s.may_arm and s.phase in _STARTING and not s.lost)
        for s in self.sessions:
            if busy >= wave:
                return
            if not s.may_arm and s.phase is Phase.PREFLIGHT:
                s.may_arm = True
                busy += 1

    def _check_streams(self, now: float) -> None:
        """Feed each session still confirming its stream plan the counts it turned off."""
        if self.stream_counts is None:
            return
        for s in self.sessions:
            if s.streams_confirmed or s.phase is not Phase.PREFLIGHT:
                continue
            s.check_streams(self.stream_counts(s.index, s.watched_streams), now)

    # ---- the round ----------------------------------------------------------------------
    def begin_round(self, targets_m: np.ndarray | None, move: np.ndarray | None,
                    now: float, timeout_s: float | None = None) -> Outgoing:
        """Start a round: vehicles with `move[0, i]` fly to `targets_m[0, i]` (mission frame,
        (1,N,2)), the others hold; returns the setpoints to send. Every live vehicle that is
        not skipped is awaited until a fresh report or the round's deadline (`timeout_s`
        after `now`, default the mission's round timeout)."""
        live = self.live()
        out: Outgoing = []
        if targets_m is not None and move is not None and live:
            lat, lon = xy_to_geodetic(targets_m[0], self.spec.origin)
        for i in live:
            s = self.sessions[i]
            go = targets_m is not None and move is not None and bool(move[0, i])
            msg = s.begin_round((float(lat[i]), float(lon[i])) if go else None, now)
            if msg is not None:
                out.append((i, msg))
        self._awaited = {i for i in live if self.sessions[i].stale_rounds < STALE_SKIP_ROUNDS
                         and self.sessions[i].report is None}
        self._deadline = now + (self.spec.round_timeout_s if timeout_s is None else timeout_s)
        self.in_round = True
        self.timed_out = False
        return out

    @property
    def awaited(self) -> int:
        """How many vehicles the open round still waits for."""
        return len(self._awaited)

    def round_done(self, now: float) -> bool:
        """True once every awaited vehicle reported (or left the rounds), or at the deadline."""
        if not self._awaited:
            return True
        if now >= self._deadline:
            self.timed_out = True
            return True
        return False

    def end_round(self, now: float) -> FleetSnapshot:
        """Close the round: the stale-vehicle rule, then the snapshot of every vehicle."""
        for i in self.live():
            s = self.sessions[i]
            if s.report is not None:
                if s.stale_rounds >= STALE_SKIP_ROUNDS:
                    s.events.append((now, "reporting again"))
                s.stale_rounds = 0
            else:
                s.stale_rounds += 1
                if s.stale_rounds == STALE_SKIP_ROUNDS:
                    s.events.append((now, "stale: no longer waited for"))
        self.in_round = False
        self._awaited = set()
        return self.snapshot()

    def snapshot(self) -> FleetSnapshot:
        """Positions and distances of every vehicle now (fresh reports where there are any;
        the last known position or distance otherwise)."""
        ss = self.sessions
        n = len(ss)
        present = np.zeros((1, n), dtype=bool)
        live = np.zeros((1, n), dtype=bool)
        lost = np.zeros((1, n), dtype=bool)
        lat, lon, reading, alt = (np.full(n, np.nan) for _ in range(4))
        nbytes = 0
        for s in ss:
            i = s.index
            live[0, i], lost[0, i] = s.ready, s.lost
            alt[i] = s.tel.alt_m
            r = s.report
            if r is not None and s.ready:
                present[0, i] = True
                lat[i], lon[i] = r.lat_deg, r.lon_deg
                reading[i] = np.nan if r.reading is None else r.reading
                nbytes += r.nbytes
            elif s.tel.pos_boot_ms >= 0:
                lat[i], lon[i] = s.tel.lat_deg, s.tel.lon_deg
        known = np.isfinite(lat)
        pos = self._last_pos.copy()
        pos[0, known] = geodetic_to_xy(lat[known], lon[known], self.spec.origin)
        d = np.where(present, self._distances(pos, reading), self._last_d)
        self._last_pos, self._last_d = pos, d
        skipped = np.array([s.ready and s.stale_rounds >= STALE_SKIP_ROUNDS for s in ss])
        return FleetSnapshot(pos, d, present, live, lost, skipped, nbytes, self.timed_out, alt)

    def _distances(self, pos_m: np.ndarray, reading: np.ndarray) -> np.ndarray:
        """The one place the sensor is chosen: (1,N) distances to the spill, from the virtual
        sensor (the world model at `pos_m`, seeded noise) or from the vehicles' readings
        (concentration -> distance through the mission's plume)."""
        if self.spec.virtual_sensor:
            return sense(pos_m, np.asarray(self.spec.spill_m), self.spec.sigma_m,
                         self._sensor_rng)
        return distance_from_concentration(reading, self.spec.plume)[None, :]

    # ---- fleet-wide state ---------------------------------------------------------------
    def live(self) -> list[int]:
        """Indices of vehicles taking part in rounds right now."""
        return [s.index for s in self.sessions if s.ready]

    def all(self, done: Callable[[VehicleSession], bool]) -> bool:
        """True when `done(s)` holds for every session."""
        return all(done(s) for s in self.sessions)

    def give_up(self, done: Callable[[VehicleSession], bool], reason: str, now: float) -> None:
        """Stop waiting for every vehicle for which `done` does not hold, for `reason`."""
        for s in self.sessions:
            if not done(s):
                s.give_up(reason.format(phase=s.phase.value), now)

    def start_landing(self, now: float) -> None:
        """Land every vehicle that flew (the outermost scope calls this on every exit path)."""
        self._awaited = set()
        self.in_round = False
        for s in self.sessions:
            s.start_landing(now)


_STARTING = (Phase.PREFLIGHT, Phase.ARMING, Phase.CLIMBING, Phase.STREAMING)


def heard(s: VehicleSession) -> bool:
    """The vehicle answered at least once."""
    return s.ever_heard


def settled(s: VehicleSession) -> bool:
    """Start-up is over for this vehicle (ready, failed, landing after a failure, or lost
    after it flew; one lost before it flew is waited for (LOST_STARTUP_GRACE_S) to rejoin)."""
    return s.phase in (Phase.READY, Phase.FAILED, Phase.DONE, Phase.LANDING, Phase.GCS) or (
        s.lost and s.flown and s.phase is not Phase.READY)


def down(s: VehicleSession) -> bool:
    """Landing is over for this vehicle: confirmed landed and disarmed, or never flown.
    A lost vehicle is not down: it is retried until it comes back or the landing times out."""
    return s.phase is Phase.DONE or s.confirmed_down
