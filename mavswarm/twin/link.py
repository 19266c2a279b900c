"""The twin server's side of a link: the shared codec (`mavswarm.mavlink_codec`: framing,
bad-input kinds, signing, parser) with the server's accounting: bytes -> messages and
messages -> bytes, every frame counted.

A `Link` wraps one `pymavlink.dialects.v20.common.MAVLink` object (`new_mav`).
Every frame that goes in or out is counted per direction, message type and bytes in a
`Traffic` counter; frames that fail (not MAVLink, bad CRC, unsigned or badly signed when a
key is set, a system id that is not the vehicle's) are counted per kind and dropped, never
raised. Datagram links (UDP) parse each datagram on its own, so a truncated or hostile
datagram cannot corrupt the next one; stream links (TCP, serial) keep the parser buffer.

Ingest fast path (unsigned UDP links with a `decode` set): a frame whose message id the twin
does not read is only framed, CRC-checked (fastcrc) and counted from its header, never
decoded; that is what lets a Python server absorb PX4's telemetry firehose. Message ids the
dialect does not know (PX4 sends 8, 380, 411, 436 from newer dialects) are counted as
`UNKNOWN_<id>` messages (not drops) and logged.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink2

from mavswarm.fastdecode import BAD_CRC, NOT_FAST, decode_frame
from mavswarm.mavlink_codec import (
    MAGIC_V1,
    MAGIC_V2,
    SIGNED_FLAG,
    drop_kind,
    header_crc_ok,
    new_mav,
    reset_parser,
)

RX = "rx"
TX = "tx"
_MSG_MAP = mavlink2.mavlink_map


@dataclass
class Traffic:
    """Message and byte counts keyed by (direction, message type), plus drops keyed by kind."""

    msgs: dict[tuple[str, str], list[int]] = field(default_factory=dict)
    drops: dict[str, int] = field(default_factory=dict)

    def add(self, direction: str, msg_type: str, nbytes: int) -> None:
        """Count one frame of `msg_type` and `nbytes` bytes in `direction` (RX or TX)."""
        key = (direction, msg_type)
        try:
            entry = self.msgs[key]
        except KeyError:
            self.msgs[key] = [1, nbytes]
            return
        entry[0] += 1
        entry[1] += nbytes

    def drop(self, kind: str, count: int = 1) -> None:
        """Count `count` dropped frames or datagrams of `kind`."""
        self.drops[kind] = self.drops.get(kind, 0) + count

    def merge(self, other: Traffic) -> None:
        """Add `other`'s counts into this counter."""
        for key, (n, b) in other.msgs.items():
            entry = self.msgs.setdefault(key, [0, 0])
            entry[0] += n
            entry[1] += b
        for kind, n in other.drops.items():
            self.drops[kind] = self.drops.get(kind, 0) + n

    def total(self, direction: str | None = None) -> tuple[int, int]:
        """(messages, bytes) over all types, for one direction or both."""
        n = b = 0
        for (d, _), (cn, cb) in self.msgs.items():
            if direction is None or d == direction:
                n += cn
                b += cb
        return n, b

    def as_dict(self) -> dict:
        """JSON-friendly nested dict: {rx: {TYPE: {msgs, bytes}}, tx: {...}, drops: {...}}."""
        out: dict = {RX: {}, TX: {}, "drops": dict(sorted(self.drops.items()))}
        for (d, t), (n, b) in sorted(self.msgs.items()):
            out[d][t] = {"msgs": n, "bytes": b}
        return out


class Link:
    """A MAVLink 2 codec for one link, counting into `traffic` and an optional shared counter.

    `expected_sysid`: frames from any other system id are dropped (counted "foreign_sysid");
    None accepts every sysid (a shared link passes `owners` to `receive` instead).
    `expected_compid`: only that component of the vehicle is accepted ("foreign_compid").
    `decode`: message ids to decode (None: all); others are counted from the header.
    `signing_key` (32 bytes): outgoing frames are signed, and unsigned or wrongly signed
    incoming frames are dropped. `on_frame(direction, raw_bytes)` sees every accepted frame
    (the tlog and the GCS bridge).
    """

    def __init__(
        self,
        *,
        expected_sysid: int | None = None,
        expected_compid: int | None = None,
        src_system: int = 255,
        src_component: int = 190,
        signing_key: bytes | None = None,
        link_id: int = 0,
        datagram: bool = True,
        traffic: Traffic | None = None,
        shared: Traffic | None = None,
        on_frame: Callable[[str, bytes], None] | None = None,
        decode: frozenset[int] | None = None,
    ) -> None:
        self.mav = new_mav(src_system, src_component, signing_key, link_id)
        self.expected_sysid = expected_sysid
        self.expected_compid = expected_compid
        self.decode = None if signing_key is not None else decode  # signed: verify everything
        self.last_accepted = 0
        self.unsigned = signing_key is None
        self.datagram = datagram
        self.traffic = traffic if traffic is not None else Traffic()
        self.shared = shared
        self.on_frame = on_frame

    def drop(self, kind: str, count: int = 1) -> None:
        """Count `count` dropped frames of `kind` here and in the shared (round) counter."""
        self.traffic.drop(kind, count)
        if self.shared is not None:
            self.shared.drop(kind, count)

    _drop = drop

    def _count(self, direction: str, msg_type: str, nbytes: int, owner=None) -> None:
        self.traffic.add(direction, msg_type, nbytes)
        if self.shared is not None:
            self.shared.add(direction, msg_type, nbytes)
        if owner is not None:
            owner.traffic.add(direction, msg_type, nbytes)

    def receive(self, data: bytes, owners: dict | None = None) -> list[mavlink2.MAVLink_message]:
        """Decode `data` (one datagram or a chunk of a stream); return the accepted messages.

        `owners` (shared links): sysid -> the vehicle's channel (with `.traffic`, `.compid`);
        frames of any other sysid are dropped. `last_accepted` counts every accepted frame,
        decoded or counted from its header.
        """
        self._owners = owners
        self.last_accepted = 0
        if self.datagram:
            return self._receive_datagram(data)
        mav = self.mav
        try:
            msgs = mav.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some malformed input even when robust
            msgs = []
            self._drop("malformed")
            reset_parser(self.mav)
        out: list = []
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                self._drop(drop_kind(getattr(m, "reason", "")))
            else:
                owner = None
                if self._owners is not None:
                    owner = self._source(m.get_srcSystem(), m.get_srcComponent())
                    if owner is False:
                        continue
                self._accept(m, out, owner)
        return out

    def _receive_datagram(self, data: bytes) -> list[mavlink2.MAVLink_message]:
        """A datagram holds whole frames: split them by their headers; decode (CRC,
        signature, payload) those the twin reads, count the others from the header."""
        out: list = []
        n = len(data)
        i = 0
        decode = self.mav.decode
        fast = self.unsigned  # a signed link verifies every frame's signature (pymavlink)
        while i < n:
            magic = data[i]  # mavlink_codec.frame_header, inlined: the ingest hot path
            if magic == MAGIC_V2 and i + 10 <= n:
                size = 12 + data[i + 1] + (13 if data[i + 2] & SIGNED_FLAG else 0)
                sysid, compid = data[i + 5], data[i + 6]
                msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
            elif magic == MAGIC_V1 and i + 6 <= n:
                size = 8 + data[i + 1]
                sysid, compid, msgid = data[i + 3], data[i + 4], data[i + 5]
            else:
                j = i + 1
                while j < n and data[j] not in (MAGIC_V2, MAGIC_V1):
                    j += 1
                self._drop("not_mavlink" if magic not in (MAGIC_V2, MAGIC_V1) else "truncated")
                i = j
                continue
            if i + size > n:
                self._drop("truncated")
                break
            owner = self._source(sysid, compid)
            if owner is False:
                i += size
                continue
            if self.decode is not None and msgid not in self.decode:
                self._count_header(data, i, size, msgid, owner)
                i += size
                continue
            m = NOT_FAST
            if fast and magic == MAGIC_V2 and not data[i + 2]:  # unsigned v2: the fast decoder
                m = decode_frame(data, i, size, msgid)
                if m is BAD_CRC:
                    self._drop("bad_crc")
                    i += size
                    continue
            try:
                if m is NOT_FAST:
                    m = decode(bytearray(data[i : i + size]))
            except Exception as exc:  # MAVError and friends: bad CRC, signature, layout
                self._drop(drop_kind(str(getattr(exc, "message", exc))))
                i += size
                continue
            i += size
            self._accept(m, out, owner)
        return out

    def _source(self, sysid: int, compid: int):
        """The owner channel (None on a dedicated link) or False for a dropped source."""
        owner = None
        if self._owners is not None:
            owner = self._owners.get(sysid)
            if owner is None:
                self._drop("foreign_sysid")
                return False
            if compid != owner.compid:
                self._drop("foreign_compid")
                return False
        elif self.expected_sysid is not None:
            if sysid != self.expected_sysid:
                self._drop("foreign_sysid")
                return False
            if self.expected_compid is not None and compid != self.expected_compid:
                self._drop("foreign_compid")
                return False
        return owner

    def _count_header(self, data: bytes, i: int, size: int, msgid: int, owner) -> None:
        """Count a frame the twin does not read: CRC-checked when the dialect knows its id."""
        frame = data if i == 0 and size == len(data) else data[i : i + size]
        cls = _MSG_MAP.get(msgid)
        if cls is None:
            name = f"UNKNOWN_{msgid}"
        else:
            if not header_crc_ok(frame, frame[0], size, msgid):
                self._drop("bad_crc")
                return
            name = cls.msgname
        self.last_accepted += 1
        self._count(RX, name, size, owner)
        if self.on_frame is not None:
            self.on_frame(RX, frame if isinstance(frame, bytes) else bytes(frame))

    def _accept(self, m: mavlink2.MAVLink_message, out: list, owner=None) -> None:
        mtype = m.get_type()
        raw = m.get_msgbuf()
        if mtype == "UNKNOWN" or mtype.startswith("UNKNOWN_"):  # a newer dialect's message
            self.last_accepted += 1
            mid = raw[7] | raw[8] << 8 | raw[9] << 16 if raw[0] == 0xFD else raw[5]
            self._count(RX, f"UNKNOWN_{mid}", len(raw), owner)
            if self.on_frame is not None:
                self.on_frame(RX, bytes(raw))
            return
        if not self.datagram and self._source(m.get_srcSystem(), m.get_srcComponent()) is False:
            return
        self.last_accepted += 1
        self._count(RX, mtype, len(raw), owner)
        if self.on_frame is not None:
            self.on_frame(RX, bytes(raw))
        out.append(m)

    def reset_stream(self) -> None:
        """Forget a partial frame (a stream link reconnected: the next bytes start afresh)."""
        reset_parser(self.mav)

    def packed(self, msg: mavlink2.MAVLink_message, buf: bytes) -> bytes:
        """Account for `buf`, the frame of `msg` framed elsewhere with this link's next
        sequence number (`BatchEncoder`, unsigned links): as `pack` does after encoding."""
        self.mav.seq = (self.mav.seq + 1) % 256
        self._count(TX, msg.get_type(), len(buf))
        if self.on_frame is not None:
            self.on_frame(TX, buf)
        return buf

    def pack(self, msg: mavlink2.MAVLink_message) -> bytes:
        """Encode `msg` with this link's sequence number (and signature), counting it as TX."""
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self._count(TX, msg.get_type(), len(buf))
        if self.on_frame is not None:
            self.on_frame(TX, buf)
        return buf

