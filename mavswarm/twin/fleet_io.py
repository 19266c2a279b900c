"""All vehicle links of a mission: per-vehicle channels over dedicated or shared transports,
and the two-way GCS bridge.

A vehicle on its own URL gets its own transport and codec (`Link`), expecting its system id
(or learning it from its first autopilot HEARTBEAT). Several vehicles listed with the same
URL share one transport and codec (one UDP port with many senders, a radio, mavlink-router)
and are demultiplexed by system id; on a shared UDP port each vehicle is answered at the
address its own frames come from (learned per sysid, re-learned only after that address has
been silent for `READDRESS_S`). Frames from a sysid nobody owns, or from a component other than
the vehicle's autopilot (`compid`, 1 unless configured), are counted and dropped. Every drop
(address, framing, CRC, signature, sysid, component) is counted per link and in the round's
counter. Every accepted frame goes to the tlog (both directions) and, for what vehicles send,
to the GCS; what the GCS sends goes to the vehicle its target_system names (0 or no target:
every vehicle), re-signed on signed links, and is reported to `on_gcs` (the twins note it).
With a `radio` plan every vehicle link runs through its own radio (`mavswarm.twin.radio`).
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from mavswarm.mavlink_codec import BatchEncoder
from mavswarm.signing import enable_signing
from mavswarm.twin.link import RX, TX, Link, Traffic
from mavswarm.twin.radio import RadioPlan
from mavswarm.twin.tlog import TlogWriter
from mavswarm.twin.transport import (
    Address,
    Endpoint,
    LinkOpenError,
    Transport,
    open_error,
    parse_url,
)
from mavswarm.twin.vehicle_session import is_autopilot_heartbeat

__all__ = ["FleetIO", "LinkOpenError", "VehicleChannel"]
OnMessage = Callable[[int, mavlink2.MAVLink_message], None]
OnLinkNote = Callable[[int, str], None]  # (vehicle index, e.g. "link closed: ...; reconnecting")
OnReconnect = Callable[[int], None]  # a vehicle's stream link connected again (index)
READDRESS_S = 3.0  # a shared port's vehicle may move to a new source address after this silence


BATCH_MIN = 8  # messages of one batched type sent together: framed by one BatchEncoder call
_BATCHED = {mavlink2.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT:
            BatchEncoder(mavlink2.MAVLink_set_position_target_global_int_message)}


@dataclass
class VehicleChannel:
    """What the server holds per vehicle: its expected sysid/compid, counters and `send`."""

    index: int
    sysid: int | None
    compid: int = 1
    traffic: Traffic = field(default_factory=Traffic)
    link: Link | None = None
    transport: Transport | None = None
    shared_link: bool = False
    addr: Address | None = None  # on a shared UDP port: where this vehicle's frames come from
    addr_seen_s: float = -1e9
    forwarder: mavlink2.MAVLink | None = None

    def send(self, msg: mavlink2.MAVLink_message, buf: bytes | None = None) -> int:
        """Encode, count and send one message to this vehicle; returns its size in bytes.
        `buf`: its frame, already encoded with this link's next sequence number (batched)."""
        buf = self.link.pack(msg) if buf is None else self.link.packed(msg, buf)
        if self.shared_link:
            self.traffic.add(TX, msg.get_type(), len(buf))
        self._write(buf)
        return len(buf)

    def _write(self, buf: bytes) -> None:
        if self.transport.multi:
            if self.addr is None:
                self.link.drop("tx_no_peer")
                return
            self.transport.send(buf, self.addr)
        else:
            self.transport.send(buf)

    def forward(self, msg: mavlink2.MAVLink_message, round_traffic: Traffic,
                on_frame: Callable[[str, bytes], None] | None) -> None:
        """Send a GCS's message to this vehicle under the GCS's own ids (re-signed if the link
        signs), counted as this vehicle's TX."""
        fwd = self.forwarder
        fwd.srcSystem, fwd.srcComponent = msg.get_srcSystem(), msg.get_srcComponent()
        buf = msg.pack(fwd)
        fwd.seq = (fwd.seq + 1) % 256
        self.traffic.add(TX, msg.get_type(), len(buf))
        round_traffic.add(TX, msg.get_type(), len(buf))
        if on_frame is not None:
            on_frame(TX, buf)
        self._write(buf)


class FleetIO:
    """Opens every link of the mission and routes decoded messages to `on_message(index, m)`.

    `sockets`: pre-bound UDP sockets per vehicle (the embedded fleet sends to them); `peers`:
    the only address each vehicle's link accepts (None entries: learn it). `on_link_note`: what
    happened to a vehicle's TCP stream (closed, reconnected), for its event list;
    `on_reconnect(index)`: that stream connected again after a close.
    """

    def __init__(
        self,
        vehicles: list[tuple[str, int | None]],
        on_message: OnMessage,
        *,
        round_traffic: Traffic,
        signing_key: bytes | None = None,
        tlog: TlogWriter | None = None,
        gcs_forward: str | None = None,
        compids: list[int] | None = None,
        on_gcs: Callable[[mavlink2.MAVLink_message], None] | None = None,
        sockets: list[socket.socket] | None = None,
        decode: frozenset[int] | None = None,
        radio: RadioPlan | None = None,
        on_link_note: OnLinkNote | None = None,
        on_reconnect: OnReconnect | None = None,
    ) -> None:
        self.on_message = on_message
        self.radio = radio
        self.on_link_note = on_link_note
        self.on_reconnect = on_reconnect
        self.round_traffic = round_traffic
        self.signing_key = signing_key
        self.tlog = tlog
        self._early: list[bytes] | None = [] if tlog is None else None
        self.on_gcs = on_gcs
        self.decode = decode
        self.gcs: Transport | None = None
        self.gcs_url = gcs_forward
        self.gcs_endpoint = parse_url(gcs_forward) if gcs_forward else None
        self.gcs_link = Link(expected_sysid=None)
        self.gcs_frames = 0
        self.gcs_to_vehicles = 0
        self.channels: list[VehicleChannel] = []
        self.transports: list[Transport] = []
        self.link_traffic: list[Traffic] = []  # per transport (drops of shared links live here)
        self._sockets = sockets
        groups: dict[str, list[int]] = {}
        for i, (url, sysid) in enumerate(vehicles):
            groups.setdefault(url.strip(), []).append(i)
            cid = compids[i] if compids is not None else 1
            self.channels.append(VehicleChannel(i, sysid, cid))
        self._groups = groups

    async def open(self) -> None:
        """Open all transports (and the GCS bridge); LinkOpenError names the failing URL."""
        try:
            if self.gcs_endpoint is not None:
                self.gcs = Transport(self.gcs_endpoint, self._from_gcs,
                                     self.gcs_link.traffic.drop)
                await self._open_one(self.gcs, self.gcs_url)
            for url, members in self._groups.items():
                ep = parse_url(url)
                if len(members) == 1:
                    await self._open_dedicated(url, ep, self.channels[members[0]])
                else:
                    await self._open_shared(url, ep, [self.channels[i] for i in members])
        except BaseException:
            self.close()
            raise

    @staticmethod
    async def _open_one(transport: Transport, url: str) -> None:
        try:
            await transport.open()
        except OSError as exc:
            raise open_error(url, transport.endpoint, exc) from None

    def send_all(self, msgs: list[tuple[int, mavlink2.MAVLink_message]]) -> int:
        """Send (vehicle index, message) pairs in order; returns the bytes sent. On unsigned
        links, BATCH_MIN or more messages of one batched type (a round's setpoints) are
        framed together by a `BatchEncoder`: the same bytes as pymavlink's, ~5x less CPU."""
        channels = self.channels
        batch = None
        if self.signing_key is None and len(msgs) >= BATCH_MIN:
            rows = [k for k, (_, m) in enumerate(msgs) if m.id in _BATCHED]
            if len(rows) >= BATCH_MIN:
                batch = dict(zip(rows, self._frames([msgs[k] for k in rows]), strict=True))
        if batch is None:
            return sum(channels[i].send(m) for i, m in msgs)
        return sum(channels[i].send(m, batch.get(k)) for k, (i, m) in enumerate(msgs))

    def _frames(self, msgs: list[tuple[int, mavlink2.MAVLink_message]]) -> list[bytes | None]:
        """Frames of `msgs` (one type per BatchEncoder call), None where pymavlink must
        encode it (a link whose own ids differ from the server's usual ones)."""
        out: list[bytes | None] = [None] * len(msgs)
        by_type: dict[int, list[int]] = {}
        for k, (_, m) in enumerate(msgs):
            by_type.setdefault(m.id, []).append(k)
        for mid, ks in by_type.items():
            links = [self.channels[msgs[k][0]].link.mav for k in ks]
            src = links[0].srcSystem, links[0].srcComponent
            seen: set[int] = set()  # a second message to one vehicle: its seq comes later
            same = []
            for k, mav in zip(ks, links, strict=True):
                i = msgs[k][0]
                if (mav.srcSystem, mav.srcComponent) == src and i not in seen:
                    seen.add(i)
                    same.append(k)
            enc = _BATCHED[mid]
            vals = {name: [getattr(msgs[k][1], name) for k in same]
                    for name in enc.msg_cls.fieldnames}
            seq = np.array([self.channels[msgs[k][0]].link.mav.seq for k in same])
            frames = enc.encode(vals, np.full(len(same), src[0]), seq, src[1])
            for k, f in zip(same, frames, strict=True):
                out[k] = f
        return out

    def attach_tlog(self, tlog: TlogWriter) -> None:
        """Start logging to `tlog` (frames seen before it existed are written first)."""
        early, self._early = self._early or [], None
        self.tlog = tlog
        for frame in early:
            tlog.write(frame)

    def _frame_hook(self, direction: str, frame: bytes) -> None:
        if self.tlog is not None:
            self.tlog.write(frame)
        elif self._early is not None and len(self._early) < 100_000:
            self._early.append(frame)
        if direction == RX and self.gcs is not None and self.gcs.send(frame):
            self.gcs_frames += 1

    def _new_link(self, sysid: int | None, compid: int | None, ep: Endpoint,
                  traffic: Traffic) -> Link:
        return Link(expected_sysid=sysid, expected_compid=compid, signing_key=self.signing_key,
                    datagram=ep.datagram, traffic=traffic, shared=self.round_traffic,
                    on_frame=self._frame_hook, decode=self.decode)

    def _forwarder(self) -> mavlink2.MAVLink:
        mav = mavlink2.MAVLink(None, 255, 0)
        if self.signing_key is not None:
            enable_signing(mav, self.signing_key, link_id=1)
        return mav

    async def _open_dedicated(self, url: str, ep: Endpoint, ch: VehicleChannel) -> None:
        link = self._new_link(ch.sysid, ch.compid, ep, ch.traffic)

        def on_data(data: bytes, _addr: Address | None) -> int:
            msgs = link.receive(data)
            for m in msgs:
                if link.expected_sysid is None and is_autopilot_heartbeat(m, ch.compid):
                    link.expected_sysid = ch.sysid = m.get_srcSystem()
                self._deliver(ch, m)
            return link.last_accepted

        sock = self._sockets[ch.index] if self._sockets is not None else None
        ch.link, ch.forwarder = link, self._forwarder()
        radio = self.radio.link([ch.index]) if self.radio is not None else None
        ch.transport = Transport(ep, on_data, link.drop, sock=sock, radio=radio,
                                 on_link=self._on_link(link, [ch]))
        await self._start(ch.transport, ch.traffic, url)

    async def _open_shared(self, url: str, ep: Endpoint, members: list[VehicleChannel]) -> None:
        traffic = Traffic()
        link = self._new_link(None, None, ep, traffic)
        by_sysid: dict[int, VehicleChannel] = {}
        for k, ch in enumerate(members):
            ch.sysid = ch.sysid if ch.sysid is not None else k + 1
            by_sysid[ch.sysid] = ch
        multi = ep.kind == "udpin"

        def on_data(data: bytes, addr: Address | None) -> int:
            for m in link.receive(data, owners=by_sysid):  # counted per owner by the link
                ch = by_sysid[m.get_srcSystem()]
                if multi and addr is not None:
                    self._learn_address(ch, addr)
                self._deliver(ch, m)
            return link.last_accepted

        plan, idx = self.radio, [ch.index for ch in members]
        transport = Transport(ep, on_data, link.drop, multi=multi,
                              radio=plan.link(idx) if plan is not None and not multi else None,
                              radio_for=plan.factory(idx) if plan is not None and multi else None,
                              on_link=self._on_link(link, members))
        for ch in members:
            ch.link, ch.transport, ch.shared_link = link, transport, True
            ch.forwarder = self._forwarder()
        await self._start(transport, traffic, url)

    def _on_link(self, link: Link, members: list[VehicleChannel]) -> Callable[[str, str], None]:
        """A stream (re)connected or closed: restart the parser; note it for the vehicles."""
        def on_link(event: str, text: str) -> None:
            if event == "connected":
                link.reset_stream()
            for ch in members:
                if text and self.on_link_note is not None:
                    self.on_link_note(ch.index, text)
                if (event == "connected" and self.on_reconnect is not None
                        and ch.transport is not None and ch.transport.connects > 1):
                    self.on_reconnect(ch.index)
        return on_link

    def link_error(self, index: int) -> str:
        """Why vehicle `index`'s stream link is not connected ('' if it is, or not TCP)."""
        t = self.channels[index].transport
        return t.last_error if t is not None else ""

    @staticmethod
    def _learn_address(ch: VehicleChannel, addr: Address) -> None:
        now = time.monotonic()
        if ch.addr == addr:
            ch.addr_seen_s = now
        elif ch.addr is None or now - ch.addr_seen_s > READDRESS_S:
            ch.addr, ch.addr_seen_s = addr, now
        # else: a second address claims a sysid whose own address is alive: not followed

    def _deliver(self, ch: VehicleChannel, m: mavlink2.MAVLink_message) -> None:
        try:
            self.on_message(ch.index, m)
        except Exception:  # a message must never take the server down: count it
            ch.link.drop("handler_error")

    def _from_gcs(self, data: bytes, _addr: Address | None) -> int:
        """The GCS's frames: to the vehicle named by target_system (0: all of them)."""
        msgs = self.gcs_link.receive(data)
        for m in msgs:
            if self.on_gcs is not None:
                self.on_gcs(m)
            target = getattr(m, "target_system", 0)
            for ch in self.channels:
                if target == 0 or ch.sysid == target:
                    ch.forward(m, self.round_traffic, self._frame_hook)
                    self.gcs_to_vehicles += 1
        return len(msgs)

    async def _start(self, transport: Transport, traffic: Traffic, url: str) -> None:
        self.transports.append(transport)
        self.link_traffic.append(traffic)
        await self._open_one(transport, url)

    def drops(self) -> Traffic:
        """All drops over all links (address, framing, CRC, signature, sysid, component)."""
        total = Traffic()
        seen: set[int] = set()
        for t in [*self.link_traffic, *(c.traffic for c in self.channels)]:
            if id(t) not in seen:
                seen.add(id(t))
                for k, v in t.drops.items():
                    total.drop(k, v)
        return total

    def close(self) -> None:
        """Close every transport (idempotent)."""
        for t in self.transports:
            t.close()
        if self.radio is not None:
            self.radio.close()
        if self.gcs is not None:
            self.gcs.close()
        if self._sockets is not None:
            for s in self._sockets:
                s.close()


def tx_rx_totals(traffic: Traffic) -> dict[str, tuple[int, int]]:
    """{'rx': (msgs, bytes), 'tx': (msgs, bytes)} of a counter."""
    return {RX: traffic.total(RX), TX: traffic.total(TX)}
