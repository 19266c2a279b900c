"""The set of vehicle twins: sessions + links + a ticker, and waiting for reports.

Incoming messages go straight to their vehicle's session; a ticker polls every session for
what is due (command retries, setpoint re-streams, watchdogs) and sends it, and sends the
GCS heartbeat (1 Hz wall clock) every vehicle link expects. `wait_reports` lets the round
loop wait until each live vehicle has a fresh report, or the timeout passes.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink2

from mavswarm.twin.fleet_io import FleetIO
from mavswarm.twin.vehicle_session import Phase, VehicleSession

GCS_HEARTBEAT_PERIOD_S = 1.0
STALL_S = 1.0  # a ticker gap longer than this is the server's stall, not a vehicle's silence


class Clock:
    """The vehicles' time base: sim time for the embedded emulator, wall time otherwise.

    `rate()` estimates vehicle seconds per wall second, to turn vehicle-time periods into
    sleeps.
    """

    def __init__(self, source: Callable[[], float] | None = None, nominal_rate: float = 1.0):
        self._source = source or time.monotonic
        self._rate = float(nominal_rate)
        self._ref = (time.monotonic(), self._source())

    def now(self) -> float:
        """Vehicle-time seconds."""
        return float(self._source())

    def rate(self) -> float:
        """Vehicle seconds per wall second (measured, smoothed)."""
        wall, vt = time.monotonic(), self._source()
        dw = wall - self._ref[0]
        if dw > 0.2:
            measured = (vt - self._ref[1]) / dw
            self._rate = 0.5 * self._rate + 0.5 * max(measured, 1e-3)
            self._ref = (wall, vt)
        return self._rate


class Twins:
    """Sessions and their links; the owner of the ticker loop."""

    def __init__(self, sessions: list[VehicleSession], clock: Clock, tick_s: float,
                 startup_wave: int = 0) -> None:
        self.sessions = sessions
        self.startup_wave = startup_wave  # at most this many vehicles arming/taking off at once
        if startup_wave > 0:
            for s in sessions:
                s.may_arm = False
        self.clock = clock
        self.tick_s = tick_s  # vehicle-time period of the ticker
        self.io: FleetIO | None = None
        self.pending: set[int] = set()
        self.changed = asyncio.Event()
        self._gcs_hb = mavlink2.MAVLink_heartbeat_message(
            mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0,
            mavlink2.MAV_STATE_ACTIVE, 3)
        self._last_gcs_hb = -1e9
        self.tick_errors = 0
        self.tick_error = ""
        self._last_stream_check = -1e9
        self._last_tick = None
        self.stalls_s = 0.0  # time the server itself was stalled (not the vehicles' fault)

    def on_message(self, index: int, msg: mavlink2.MAVLink_message) -> None:
        """Route one decoded message to its session; wake the round loop on a fresh report."""
        s = self.sessions[index]
        if not s.sysid and self.io.channels[index].sysid:
            s.learn_sysid(self.io.channels[index].sysid)
        s.handle(msg, self.clock.now())
        if index in self.pending and s.report is not None:
            self.pending.discard(index)
            if not self.pending:
                self.changed.set()

    def pace_startup(self) -> None:
        """Hand out arming tokens in waves: while fewer than `startup_wave` vehicles are between
        ARM and OFFBOARD, the next waiting vehicles (in index order) may arm."""
        if self.startup_wave <= 0:
            return
        busy = sum(1 for s in self.sessions if s.may_arm and s.phase in _STARTING and not s.lost)
        for s in self.sessions:
            if busy >= self.startup_wave:
                return
            if not s.may_arm and s.phase is Phase.PREFLIGHT:
                s.may_arm = True
                busy += 1

    def send_due(self) -> None:
        """One ticker step: poll every session and send what is due."""
        now = self.clock.now()
        channels = self.io.channels
        if self._last_tick is not None and now - self._last_tick > STALL_S:
            # the server got no CPU for a while: its vehicles' heartbeats are still queued in
            # the sockets, so that time does not count towards their heartbeat timeout
            gap = now - self._last_tick
            self.stalls_s += gap
            for s in self.sessions:
                s.last_heartbeat_s += gap
        self._last_tick = now
        self.pace_startup()
        for s in self.sessions:
            for m in s.poll(now):
                channels[s.index].send(m)
        wall = time.monotonic()
        if wall - self._last_gcs_hb >= GCS_HEARTBEAT_PERIOD_S:
            self._last_gcs_hb = wall
            for ch in channels:
                ch.send(self._gcs_hb)
        if wall - self._last_stream_check >= 0.25:
            self._last_stream_check = wall
            self.check_streams(now)
        if self.pending:
            gone = [i for i in self.pending if not self.sessions[i].ready]
            if gone:
                self.pending.difference_update(gone)
                if not self.pending:
                    self.changed.set()

    def check_streams(self, now: float) -> None:
        """Feed each session still confirming its stream plan the counts it turned off."""
        for s in self.sessions:
            if s.streams_confirmed or s.phase is not Phase.PREFLIGHT:
                continue
            msgs = self.io.channels[s.index].traffic.msgs
            counts = {}
            for mid in s.watched_streams:
                cls = mavlink2.mavlink_map.get(mid)
                entry = msgs.get(("rx", cls.msgname)) if cls is not None else None
                counts[mid] = entry[0] if entry else 0
            s.check_streams(counts, now)

    def on_gcs_message(self, msg: mavlink2.MAVLink_message) -> None:
        """A GCS frame on its way to the vehicles: sessions note what it overrides."""
        target = getattr(msg, "target_system", 0)
        now = self.clock.now()
        for s in self.sessions:
            if target == 0 or s.sysid == target:
                s.note_gcs(msg, now)

    async def tick_forever(self) -> None:
        """Run `send_due` every `tick_s` of vehicle time (at least every 50 ms wall); an error
        in one tick is counted and the ticker goes on (it carries the landing commands)."""
        while True:
            try:
                self.send_due()
            except Exception as exc:  # never let the ticker die: it lands the swarm
                self.tick_errors += 1
                self.tick_error = f"{type(exc).__name__}: {exc}"
            await asyncio.sleep(min(0.05, max(5e-4, self.tick_s / self.clock.rate())))

    async def wait_reports(self, members: list[int], timeout_wall_s: float) -> bool:
        """Wait until every member has a fresh report or is no longer live, or the timeout;
        False when the timeout ended the wait."""
        self.pending = {i for i in members if self.sessions[i].report is None}
        self.changed.clear()
        if not self.pending:
            return True
        try:
            await asyncio.wait_for(self.changed.wait(), timeout_wall_s)
            return True
        except TimeoutError:
            return False
        finally:
            self.pending = set()

    async def wait_phases(self, done: Callable[[VehicleSession], bool], timeout_wall_s: float,
                          poll_wall_s: float = 0.02,
                          report: Callable[[], None] | None = None) -> bool:
        """Wait until `done(s)` holds for every session; False on timeout. `report` is
        called about twice a second (progress)."""
        deadline = time.monotonic() + timeout_wall_s
        shown = 0.0
        while not all(done(s) for s in self.sessions):
            now = time.monotonic()
            if now > deadline:
                return False
            if report is not None and now - shown >= 0.5:
                shown = now
                report()
            await asyncio.sleep(poll_wall_s)
        return True

    def live(self) -> list[int]:
        """Indices of vehicles taking part in rounds right now."""
        return [s.index for s in self.sessions if s.ready]


_STARTING = (Phase.PREFLIGHT, Phase.ARMING, Phase.CLIMBING, Phase.STREAMING)


def settled(s: VehicleSession) -> bool:
    """Start-up is over for this vehicle (ready, failed, landing after a failure, or lost
    before ready)."""
    return s.phase in (Phase.READY, Phase.FAILED, Phase.DONE, Phase.LANDING, Phase.GCS) or (
        s.lost and s.phase is not Phase.READY)


def down(s: VehicleSession) -> bool:
    """Landing is over for this vehicle: confirmed landed and disarmed, or never flown.
    A lost vehicle is not down: it is retried until it comes back or the landing times out."""
    return s.phase is Phase.DONE or s.confirmed_down
