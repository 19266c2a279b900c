"""The radio on the live wire: loss, latency and jitter applied to the real MAVLink frames of
each vehicle link, both directions, seeded per link, with frame accounting per round.

What the wire carries (`link_impairment`): for `dt` each vehicle's link *is* the radio of the
paper's scheme, so the mission's `scheme.channel` (loss, latency_ms, jitter_ms) applies to it
and the core runs the dt exchange without a channel of its own (`core_scheme`): a lost uplink
is a twin without a fresh report, a lost downlink is a vehicle that keeps its last setpoint,
and what the core sees is what came through. For `bs`, `d2d` and plug-in schemes the exchange
between UAVs stays modelled by the core's channel, and the vehicle link stands for the on-board
companion link: lossless unless the mission sets `vehicles.link` (loss, latency_ms, jitter_ms).

A transmission on the wire is one MAVLink frame (a UDP datagram may hold several; each is
lost or delayed on its own). Each frame is lost with probability `loss` and otherwise
delivered after `latency + U(-jitter, +jitter)` (wall clock, as every timeout of the server);
without jitter frames keep their order on a link, with jitter a later frame may overtake an
earlier one (PX4 tolerates it: setpoints carry absolute targets, telemetry carries its boot
time). Each direction of each link draws from its own stream, seeded from (mission seed,
link, direction), so a link's fate depends on its own frames only.

Accounting (`RadioTally`): every frame is counted once, when the channel resolves it (sent
by the server: at send time; sent by the vehicle: when it would arrive), as sent and then
delivered or lost, split into decision and background frames:
- downlink decision frames: the setpoint frames carrying the round's new target until one
  gets through (the round's setpoint and its re-streams; later re-streams, and those of a
  vehicle holding its target, are background);
- uplink decision frames: the frames that could carry the round's report (the reading after
  the vehicle has arrived, or for the virtual sensor the position at the target), until one
  gets through and becomes the report; a delivered frame is a decision frame exactly when the
  twin made its report from it (seen after delivery), a lost one when it could have been;
- everything else (telemetry streams, heartbeats, commands, later re-streams) is background.
So on a lossless link a round costs one decision frame per report and per setpoint (2I for
`dt`), and each lost try adds one, as a retried leg of the offline channel does.
"""

from __future__ import annotations

import asyncio
import heapq
import math
import random
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from mavswarm.mavlink_codec import StreamFramer, msgid_of, split_datagram  # noqa: F401

UP, DOWN = "up", "down"
_SETPOINT_ID = mavlink2.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT
_POSITION_ID = mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
_READING_ID = mavlink2.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT
FIELDS = tuple(f"{d}_{c}_{o}" for d in (UP, DOWN) for c in ("decision", "background")
               for o in ("sent", "delivered", "lost"))
_Key = tuple[str, bool]


@dataclass(frozen=True)
class Impairment:
    """What the wire does to each frame: lost with `loss`, else delayed by `latency_s` plus a
    uniform jitter in [-jitter_s, +jitter_s] (wall seconds)."""

    loss: float = 0.0
    latency_s: float = 0.0
    jitter_s: float = 0.0

    @property
    def active(self) -> bool:
        """True when the wire changes anything."""
        return self.loss > 0 or self.latency_s > 0 or self.jitter_s > 0

    def as_dict(self) -> dict:
        """JSON-friendly, in the mission's units."""
        return {"loss": self.loss, "latency_ms": self.latency_s * 1e3,
                "jitter_ms": self.jitter_s * 1e3}


def link_impairment(mission) -> tuple[Impairment, str]:
    """The impairment of every vehicle link of `mission` and where it comes from."""
    link = mission.vehicles.link
    if mission.scheme.kind == "dt":
        ch = mission.scheme.channel
        return Impairment(ch.loss, ch.latency_ms / 1e3, ch.jitter_ms / 1e3), "scheme.channel"
    if link is not None:
        return Impairment(link.loss, link.latency_ms / 1e3, link.jitter_ms / 1e3), \
            "vehicles.link"
    return Impairment(), "lossless companion link"


def core_scheme(mission):
    """The scheme the core runs live: for `dt` without its channel's loss (the wire loses
    the frames instead), otherwise the mission's own."""
    s = mission.scheme
    if s.kind != "dt" or s.channel.loss == 0:
        return s
    return replace(s, channel=replace(s.channel, loss=0.0))


def link_seed(seed: int, link: int, direction: str) -> int:
    """The seed of one direction of one link."""
    ss = np.random.SeedSequence([seed, 0x52414449, link, 0 if direction == UP else 1])
    return int(ss.generate_state(1, np.uint64)[0])


# ---- frames ----------------------------------------------------------------------------
def setpoint_target(frame: bytes) -> tuple[int, bytes] | None:
    """(target_system, lat/lon/alt bytes) of a SET_POSITION_TARGET_GLOBAL_INT frame, else
    None."""
    if msgid_of(frame) != _SETPOINT_ID or frame[0] != 0xFD:
        return None
    payload = bytes(frame[10:10 + frame[1]]).ljust(53, b"\0")  # MAVLink 2 trims zeros
    return payload[50], payload[4:16]


_decoder = mavlink2.MAVLink(None)
_decoder.robust_parsing = True


def decode_frame(frame: bytes) -> mavlink2.MAVLink_message | None:
    """One frame decoded (CRC checked), or None."""
    try:
        return _decoder.decode(bytearray(frame))
    except Exception:  # bad CRC, layout: the codec of the link counts it when delivered
        return None


# ---- accounting ----------------------------------------------------------------------------
@dataclass
class RadioTally:
    """Frames (and bytes) the channel resolved, keyed by (direction, decision?)."""

    sent: dict[_Key, list[int]] = field(default_factory=dict)
    lost: dict[_Key, list[int]] = field(default_factory=dict)

    def add(self, direction: str, decision: bool, lost: bool, nbytes: int) -> None:
        """Count one frame."""
        key = (direction, decision)
        for table, yes in ((self.sent, True), (self.lost, lost)):
            if yes:
                entry = table.setdefault(key, [0, 0])
                entry[0] += 1
                entry[1] += nbytes

    def clear(self) -> None:
        """Start counting afresh (a new round)."""
        self.sent.clear()
        self.lost.clear()

    def frames(self, direction: str, decision: bool) -> tuple[int, int, int]:
        """(sent, delivered, lost) frames of one direction and class."""
        sent = self.sent.get((direction, decision), (0, 0))[0]
        lost = self.lost.get((direction, decision), (0, 0))[0]
        return sent, sent - lost, lost

    def decision_bytes(self) -> int:
        """Bytes of every decision frame sent, both directions."""
        return sum(self.sent.get((d, True), (0, 0))[1] for d in (UP, DOWN))

    def background_bytes(self) -> int:
        """Bytes of every background frame sent, both directions."""
        return sum(self.sent.get((d, False), (0, 0))[1] for d in (UP, DOWN))

    def fields(self) -> dict[str, int]:
        """The rounds.csv columns: {up,down}_{decision,background}_{sent,delivered,lost}."""
        out = {}
        for d in (UP, DOWN):
            for c, dec in (("decision", True), ("background", False)):
                for o, v in zip(("sent", "delivered", "lost"), self.frames(d, dec), strict=True):
                    out[f"{d}_{c}_{o}"] = v
        return out


# ---- one link's radio ----------------------------------------------------------------------
class _Direction:
    """One direction of one link: draws, delay queue, delivery."""

    def __init__(self, imp: Impairment, seed: int) -> None:
        self.imp = imp
        self.rng = random.Random(seed)
        self.queue: list[tuple] = []
        self.seq = 0
        self.timer: asyncio.TimerHandle | None = None

    def lost(self) -> bool:
        return self.imp.loss > 0 and self.rng.random() < self.imp.loss

    def delay_s(self) -> float:
        imp = self.imp
        if imp.jitter_s > 0:
            return max(0.0, imp.latency_s + imp.jitter_s * (2.0 * self.rng.random() - 1.0))
        return imp.latency_s

    def schedule(self, delay: float, item: tuple, run: Callable[[tuple], None]) -> None:
        loop = asyncio.get_running_loop()
        self.seq += 1
        due = loop.time() + delay
        heapq.heappush(self.queue, (due, self.seq, item))
        if self.timer is None or due < self.timer.when():
            if self.timer is not None:
                self.timer.cancel()
            self.timer = loop.call_at(due, self._flush, run)

    def _flush(self, run: Callable[[tuple], None]) -> None:
        self.timer = None
        loop = asyncio.get_running_loop()
        now = loop.time()
        q = self.queue
        while q and q[0][0] <= now + 1e-4:
            run(heapq.heappop(q)[2])
        if q:
            self.timer = loop.call_at(q[0][0], self._flush, run)

    def close(self) -> None:
        if self.timer is not None:
            self.timer.cancel()
            self.timer = None
        self.queue.clear()


class LinkRadio:
    """The radio of one vehicle link (or of one remote address on a shared port).

    `uplink(frames, deliver)`: frames the vehicle sent, each lost or handed to
    `deliver(frame)` after its delay; `downlink(frames, write)`: frames the server sends.
    `is_report(frame)` says whether a lost uplink frame could have carried the round's report;
    `report_mark(frame)` (reports made so far by the frame's vehicle) tells, read before and
    after a delivery, whether the delivered frame made one (without it, `is_report` decides);
    `order_of(target_sysid, lat/lon/alt bytes)` names the order a setpoint
    carries (default: its target), so that the tries of one order until it gets through are
    its decision frames. Counts go to this link's tally and every tally in `tallies`.
    """

    def __init__(self, imp: Impairment, seed: int, link: int, tallies: Sequence[RadioTally],
                 is_report: Callable[[bytes], bool] | None = None,
                 order_of: Callable[[int, bytes], object] | None = None,
                 report_mark: Callable[[bytes], int] | None = None) -> None:
        self.imp = imp
        self.tally = RadioTally()
        self.tallies = (self.tally, *tallies)
        self.is_report = is_report or (lambda _frame: False)
        self.report_mark = report_mark
        self.order_of = order_of or (lambda _sysid, where: where)
        self._up = _Direction(imp, link_seed(seed, link, UP))
        self._down = _Direction(imp, link_seed(seed, link, DOWN))
        self._delivered: dict[int, object] = {}  # target sysid -> last order through
        self._delayed = imp.latency_s > 0 or imp.jitter_s > 0

    def _count(self, direction: str, decision: bool, lost: bool, nbytes: int) -> None:
        for t in self.tallies:
            t.add(direction, decision, lost, nbytes)

    # ---- vehicle -> server ----------------------------------------------------------------
    def uplink(self, frames: list[bytes], deliver: Callable[[bytes], None]) -> None:
        """Frames from the vehicle: each lost or delivered after its delay."""
        d = self._up
        for frame in frames:
            lost = d.lost()
            if self._delayed:
                d.schedule(d.delay_s(), (frame, lost, deliver), self._arrive)
            else:
                self._arrive((frame, lost, deliver))

    def _arrive(self, item: tuple) -> None:
        frame, lost, deliver = item
        mark = self.report_mark
        if lost or mark is None:
            self._count(UP, self.is_report(frame), lost, len(frame))
            if not lost:
                deliver(frame)
            return
        before = mark(frame)
        deliver(frame)  # the twin takes it in now (synchronously)
        self._count(UP, mark(frame) != before, False, len(frame))

    # ---- server -> vehicle ----------------------------------------------------------------
    def downlink(self, frames: list[bytes], write: Callable[[bytes], None]) -> None:
        """Frames to the vehicle: counted now, each lost or written after its delay."""
        d = self._down
        for frame in frames:
            lost = d.lost()
            decision = False
            sp = setpoint_target(frame)
            if sp is not None:
                order = self.order_of(*sp)
                decision = self._delivered.get(sp[0]) != order
                if decision and not lost:
                    self._delivered[sp[0]] = order
            self._count(DOWN, decision, lost, len(frame))
            if lost:
                continue
            if self._delayed:
                d.schedule(d.delay_s(), (frame, write), _write)
            else:
                write(frame)

    def close(self) -> None:
        """Drop what is still in flight (the link is closing)."""
        self._up.close()
        self._down.close()


def _write(item: tuple) -> None:
    frame, write = item
    write(frame)


class RadioPlan:
    """The radios of a mission's vehicle links: one per link, numbered in the order links
    open (one per remote address on a shared UDP port); the round and run tallies.

    `report_tap(indices, frame)`: whether `frame` could carry the round's report of one of
    the vehicles `indices` of the link (see `carries_report`); `order_tap(indices, sysid,
    where)`: the order a setpoint to `sysid` carries (see `order_tap`).
    """

    def __init__(self, imp: Impairment, seed: int, source: str = "",
                 report_tap: Callable[[Sequence[int], bytes], bool] | None = None,
                 order_tap: Callable[[Sequence[int], int, bytes], object] | None = None,
                 mark_tap: Callable[[Sequence[int], bytes], int] | None = None,
                 ) -> None:
        self.imp = imp
        self.seed = seed
        self.source = source
        self.report_tap = report_tap
        self.order_tap = order_tap
        self.mark_tap = mark_tap
        self.round = RadioTally()
        self.total = RadioTally()
        self.radios: list[LinkRadio] = []
        self.by_vehicle: dict[int, LinkRadio] = {}

    def link(self, indices: Sequence[int]) -> LinkRadio:
        """A new radio for a link serving vehicles `indices`."""
        tap, otap, mtap = self.report_tap, self.order_tap, self.mark_tap
        members = tuple(indices)
        is_report = (lambda frame: tap(members, frame)) if tap is not None else None
        order_of = (lambda sysid, where: otap(members, sysid, where)) if otap else None
        mark = (lambda frame: mtap(members, frame)) if mtap is not None else None
        radio = LinkRadio(self.imp, self.seed, len(self.radios), (self.round, self.total),
                          is_report, order_of, mark)
        self.radios.append(radio)
        if len(members) == 1:
            self.by_vehicle[members[0]] = radio
        return radio

    def factory(self, indices: Sequence[int]) -> Callable[[object], LinkRadio]:
        """Radios per remote address of a shared link (created on first use)."""
        per_addr: dict[object, LinkRadio] = {}

        def radio_for(addr: object) -> LinkRadio:
            r = per_addr.get(addr)
            if r is None:
                r = per_addr[addr] = self.link(indices)
            return r
        return radio_for

    def new_round(self) -> None:
        """Reset the round tally (the round loop calls it as a round begins)."""
        self.round.clear()

    def close(self) -> None:
        """Cancel every delayed frame."""
        for r in self.radios:
            r.close()

    def summary(self) -> dict:
        """summary.json's `traffic.radio`."""
        return {"impairment": self.imp.as_dict(), "from": self.source,
                "frames": self.total.fields()}


def carries_report(session, frame: bytes) -> bool:
    """Whether `frame`, arriving now, could carry `session`'s report of this round: the
    reading after the vehicle arrived (vehicle sensor), or a position at the target (virtual
    sensor), while the twin waits for it. Reads the session; changes nothing."""
    if session.report is not None or not session.awaiting_report or not session.ready:
        return False  # a lost vehicle's frame is no round's report (`FleetRound.begin_round`)
    mid = msgid_of(frame)
    if mid not in (_POSITION_ID, _READING_ID) or len(frame) < 10:
        return False
    if frame[0] == 0xFD and (frame[5] != session.sysid or frame[6] != session.compid):
        return False
    virtual = session.cfg.virtual_sensor
    if (mid == _POSITION_ID) != virtual:
        return False
    if not virtual and session.arrived_boot_ms is None:
        return False
    m = decode_frame(frame)
    if m is None:
        return False
    if virtual:
        return session.reaches_target(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3,
                                      math.hypot(m.vx, m.vy) * 0.01, m.time_boot_ms)
    name = m.name.decode() if isinstance(m.name, bytes) else m.name
    return (name == session.cfg.sensor_name and m.time_boot_ms >= session.arrived_boot_ms
            and math.isfinite(m.value))


def report_tap(sessions: Sequence) -> Callable[[Sequence[int], bytes], bool]:
    """`RadioPlan.report_tap` over the twins' sessions (on a shared link the frame's system
    id picks the vehicle)."""
    def tap(indices: Sequence[int], frame: bytes) -> bool:
        if len(indices) == 1:
            return carries_report(sessions[indices[0]], frame)
        if len(frame) < 10 or frame[0] != 0xFD:
            return False
        for i in indices:
            if sessions[i].sysid == frame[5]:
                return carries_report(sessions[i], frame)
        return False
    return tap


def mark_tap(sessions: Sequence) -> Callable[[Sequence[int], bytes], int]:
    """`RadioPlan.mark_tap` over the twins' sessions: the reports made so far by the frame's
    vehicle (on a shared link its system id picks the vehicle; -1: none of the link's)."""
    def tap(indices: Sequence[int], frame: bytes) -> int:
        if len(indices) == 1:
            return sessions[indices[0]].reports_made
        if len(frame) < 10 or frame[0] != 0xFD:
            return -1
        for i in indices:
            if sessions[i].sysid == frame[5]:
                return sessions[i].reports_made
        return -1
    return tap


def order_tap(sessions: Sequence) -> Callable[[Sequence[int], int, bytes], object]:
    """`RadioPlan.order_tap` over the twins' sessions: a setpoint carries (vehicle, number of
    the order the round loop gave it); start-up and landing setpoints are order 0."""
    def tap(indices: Sequence[int], sysid: int, where: bytes) -> object:
        for i in indices:
            s = sessions[i]
            if len(indices) == 1 or s.sysid == sysid:
                return (i, s.orders)
        return where
    return tap


def radio_plan(mission, sessions: Sequence) -> RadioPlan | None:
    """The mission's radio plan, or None when every link is a clean wire."""
    imp, source = link_impairment(mission)
    if not imp.active:
        return None
    return RadioPlan(imp, mission.seed, source, report_tap(sessions), order_tap(sessions),
                     mark_tap(sessions))


def check_live_link(mission) -> None:
    """MissionError unless a round trip on the wire (2 x (latency + jitter)) fits in
    flight.round_timeout_s: otherwise no report could ever come back within a round."""
    from mavswarm.schema import MissionError

    imp, source = link_impairment(mission)
    trip = 2.0 * (imp.latency_s + imp.jitter_s)
    timeout = mission.flight.round_timeout_s
    if trip >= timeout:
        key = "scheme.channel" if source == "scheme.channel" else "vehicles.link"
        raise MissionError(
            f"{key}.latency_ms: a round trip on the wire takes up to {trip * 1e3:g} ms "
            f"(2 x (latency_ms + jitter_ms)), not less than flight.round_timeout_s = "
            f"{timeout:g} s: no report could come back within a round")
