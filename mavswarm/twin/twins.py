"""The set of vehicle twins: sessions + links + a ticker, and waiting for reports.

Incoming messages go straight to their vehicle's session; a ticker polls every session for
what is due (command retries, setpoint re-streams, watchdogs) and sends it, and sends the
GCS heartbeat (1 Hz wall clock) every vehicle link expects. `wait_reports` lets the round
loop wait until each live vehicle has a fresh report, or the timeout passes.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink2

from mavswarm.twin.fleet_io import FleetIO
from mavswarm.twin.vehicle_session import Phase, VehicleSession

GCS_HEARTBEAT_PERIOD_S = 1.0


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

    def __init__(self, sessions: list[VehicleSession], clock: Clock, tick_s: float) -> None:
        self.sessions = sessions
        self.clock = clock
        self.tick_s = tick_s  # vehicle-time period of the ticker
        self.io: FleetIO | None = None
        self.pending: set[int] = set()
        self.changed = asyncio.Event()
        self._gcs_hb = mavlink2.MAVLink_heartbeat_message(
            mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0,
            mavlink2.MAV_STATE_ACTIVE, 3)
        self._last_gcs_hb = -1e9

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

    def send_due(self) -> None:
        """One ticker step: poll every session and send what is due."""
        now = self.clock.now()
        channels = self.io.channels
        for s in self.sessions:
            for m in s.poll(now):
                channels[s.index].send(m)
        wall = time.monotonic()
        if wall - self._last_gcs_hb >= GCS_HEARTBEAT_PERIOD_S:
            self._last_gcs_hb = wall
            for ch in channels:
                ch.send(self._gcs_hb)
        if self.pending:
            gone = [i for i in self.pending if not self.sessions[i].ready]
            if gone:
                self.pending.difference_update(gone)
                if not self.pending:
                    self.changed.set()

    async def tick_forever(self) -> None:
        """Run `send_due` every `tick_s` of vehicle time (at least every 50 ms wall)."""
        while True:
            self.send_due()
            await asyncio.sleep(min(0.05, max(5e-4, self.tick_s / self.clock.rate())))

    async def wait_reports(self, members: list[int], timeout_wall_s: float) -> None:
        """Wait until every member has a fresh report or is no longer live, or the timeout."""
        self.pending = {i for i in members if self.sessions[i].report is None}
        self.changed.clear()
        if not self.pending:
            return
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self.changed.wait(), timeout_wall_s)
        self.pending = set()

    async def wait_phases(self, done: Callable[[VehicleSession], bool], timeout_wall_s: float,
                          poll_wall_s: float = 0.02,
                          on_poll: Callable[[bool], None] | None = None) -> bool:
        """Wait until `done(s)` holds for every session; False on timeout.

        `on_poll(final)` is called at each poll (a progress hook: it reports the phases).
        """
        deadline = time.monotonic() + timeout_wall_s
        while not all(done(s) for s in self.sessions):
            if time.monotonic() > deadline:
                if on_poll is not None:
                    on_poll(True)
                return False
            if on_poll is not None:
                on_poll(False)
            await asyncio.sleep(poll_wall_s)
        if on_poll is not None:
            on_poll(True)
        return True

    def live(self) -> list[int]:
        """Indices of vehicles taking part in rounds right now."""
        return [s.index for s in self.sessions if s.ready]


def settled(s: VehicleSession) -> bool:
    """Start-up is over for this vehicle (ready, failed, or lost before ready)."""
    return s.phase in (Phase.READY, Phase.FAILED, Phase.DONE) or (s.lost and s.phase
                                                                    is not Phase.READY)


def landed(s: VehicleSession) -> bool:
    """Landing is over for this vehicle (or it cannot be reached)."""
    return s.phase in (Phase.DONE, Phase.FAILED, Phase.CONNECTING) or s.lost
