"""One MAVLink 2 codec for both sides of the wire: the twin server (`mavswarm.twin.link`, the
radio in `mavswarm.twin.transport`) and the emulator (`sim_backend.engine`).

- Framing: `frame_size` / `frame_header` read a frame's length and (sysid, compid, msgid) from
  its header; `split_datagram` cuts a datagram into frames, `StreamFramer` a byte stream (TCP,
  serial), each keeping junk apart for the codec to count; `msgid_of` reads one frame's id.
- Bad input, by kind (`BAD_INPUT_KINDS`): `drop_kind` maps pymavlink's reasons (bad prefix,
  CRC, signature) to the kind names both sides count; `header_crc_ok` checks a frame's CRC
  from its bytes alone, for frames the twin counts without decoding.
- Parsers: `new_mav` makes one pymavlink `MAVLink` object per link (generated `common`
  dialect, robust parsing, never `mavutil` globals) and, with a 32-byte key, MAVLink 2
  signing (`mavswarm.signing.enable_signing`); `reset_parser` forgets a half-parsed frame.
- `Codec`: one link's parse and pack with every kind of bad input counted (the emulator's
  vehicle links; the twin's `Link` adds the server's accounting on the same parts).
- Batch encoding: `BatchEncoder` frames one message type for many senders at once with numpy,
  byte for byte what pymavlink's `pack` produces (trailing-zero payload truncation,
  CRC-16/MCRF4XX with crc_extra); the emulator uses it for unsigned telemetry streams.
"""

from __future__ import annotations

import re
from collections import Counter

import numpy as np
from fastcrc.crc16 import mcrf4xx
from pymavlink.dialects.v20 import common as mavlink2

from mavswarm.fastdecode import BAD_CRC, NOT_FAST, decode_frame
from mavswarm.signing import enable_signing

SIGNED_FLAG = 0x01  # MAVLink 2 incompat flag: the frame carries a 13-byte signature
MAGIC_V2, MAGIC_V1 = 0xFD, 0xFE
# what either side counts as bad input (each a counter name in traffic drops / link counts)
BAD_INPUT_KINDS = ("not_mavlink", "truncated", "bad_crc", "bad_signature", "unsigned",
                   "malformed", "unknown_msgid", "foreign_sysid", "foreign_compid")
UNSIGNED_OK = frozenset({"HEARTBEAT", "RADIO_STATUS"})  # accepted unsigned on a signed link
_MSG_MAP = mavlink2.mavlink_map
CRC_EXTRA = {mid: bytes((cls.crc_extra,)) for mid, cls in _MSG_MAP.items()}


# ---- framing ---------------------------------------------------------------------------
def frame_size(data: bytes | bytearray, i: int) -> int:
    """Length of the MAVLink frame starting at data[i] (0: no magic there; may exceed the
    data when the frame is incomplete)."""
    magic = data[i]
    n = len(data) - i
    if magic == MAGIC_V2:
        if n < 3:
            return n + 1
        return 12 + data[i + 1] + (13 if data[i + 2] & SIGNED_FLAG else 0)
    if magic == MAGIC_V1:
        return 8 + data[i + 1] if n >= 2 else n + 1
    return 0


def frame_header(data: bytes | bytearray, i: int) -> tuple[int, int, int, int] | None:
    """(size, sysid, compid, msgid) of the frame starting at data[i], or None when there is
    no magic or not a whole header there (the size may exceed the data: truncated)."""
    magic = data[i]
    if magic == MAGIC_V2 and i + 10 <= len(data):
        return (12 + data[i + 1] + (13 if data[i + 2] & SIGNED_FLAG else 0), data[i + 5],
                data[i + 6], data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16)
    if magic == MAGIC_V1 and i + 6 <= len(data):
        return 8 + data[i + 1], data[i + 3], data[i + 4], data[i + 5]
    return None


def msgid_of(frame: bytes) -> int:
    """Message id from a frame's header (-1 when it is no complete header)."""
    h = frame_header(frame, 0) if frame else None
    return -1 if h is None else h[3]


def _next_magic(data: bytes | bytearray, i: int) -> int:
    n = len(data)
    j = i + 1
    while j < n and data[j] not in (MAGIC_V2, MAGIC_V1):
        j += 1
    return j


def split_datagram(data: bytes) -> list[bytes]:
    """The frames of one datagram; bytes that are not a frame (junk, a truncated tail) come
    out as chunks of their own, for the codec to count."""
    out: list[bytes] = []
    n, i = len(data), 0
    while i < n:
        size = frame_size(data, i)
        if size == 0:
            j = _next_magic(data, i)
            out.append(data[i:j])
            i = j
            continue
        end = min(n, i + size)
        out.append(data if i == 0 and end == n else data[i:end])
        i = end
    return out


class StreamFramer:
    """Cuts a byte stream (TCP, serial) into frames, keeping an incomplete tail."""

    def __init__(self) -> None:
        self.buf = bytearray()

    def feed(self, data: bytes) -> list[bytes]:
        """Append `data`; return every complete frame (and junk chunk) now available."""
        buf = self.buf
        buf += data
        out: list[bytes] = []
        i, n = 0, len(buf)
        while i < n:
            size = frame_size(buf, i)
            if size == 0:
                j = _next_magic(buf, i)
                out.append(bytes(buf[i:j]))
                i = j
            elif i + size <= n:
                out.append(bytes(buf[i:i + size]))
                i += size
            else:
                break
        del buf[:i]
        return out


# ---- bad input -------------------------------------------------------------------------
def drop_kind(reason: str) -> str:
    """The bad-input kind of a pymavlink bad-data reason (BAD_DATA.reason, MAVError)."""
    r = reason.lower()
    if "signature" in r:
        return "bad_signature"
    if "crc" in r:
        return "bad_crc"
    if "prefix" in r:
        return "not_mavlink"
    return "malformed"


def header_crc_ok(frame: bytes | bytearray, magic: int, size: int, msgid: int) -> bool | None:
    """Whether a whole frame's CRC checks out, from its bytes alone (no decode); None when
    the dialect does not know `msgid` (its crc_extra is unknown)."""
    extra = CRC_EXTRA.get(msgid)
    if extra is None:
        return None
    end = size - (13 if magic == MAGIC_V2 and frame[2] & SIGNED_FLAG else 0) - 2
    return mcrf4xx(extra, mcrf4xx(frame[1:end], 0xFFFF)) == (frame[end] | frame[end + 1] << 8)


# ---- parsers ---------------------------------------------------------------------------
def new_mav(src_system: int = 255, src_component: int = 190, signing_key: bytes | None = None,
            link_id: int = 0, accept_unsigned: bool = False) -> mavlink2.MAVLink:
    """One link's pymavlink parser/packer: robust parsing; with `signing_key` (32 bytes)
    everything sent is signed and unsigned input is rejected unless `accept_unsigned`."""
    mav = mavlink2.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
    mav.robust_parsing = True
    if signing_key is not None:
        enable_signing(mav, signing_key, link_id, accept_unsigned=accept_unsigned)
    return mav


def reset_parser(mav: mavlink2.MAVLink) -> None:
    """Forget any half-parsed frame (a datagram boundary, or after malformed input)."""
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
    mav.have_prefix_error = False


class Codec:
    """One link's MAVLink codec with bad input counted by kind (`counts`): parse datagrams
    (split by their headers, each frame decoded on its own) or, with `stream`, a byte
    stream; pack with a given sequence number, signed when the link has a key (unsigned
    input then passes only for UNSIGNED_OK messages, the rest is counted `unsigned` or
    `bad_signature`)."""

    def __init__(self, sysid: int, compid: int = 1, signing_key: bytes | None = None,
                 stream: bool = False) -> None:
        self.stream = stream
        self.mav = new_mav(sysid, compid, signing_key, accept_unsigned=True)
        self.counts: Counter = Counter()
        self.signed = signing_key is not None
        self.last_signed = 0  # correctly signed messages in the last datagram

    def parse(self, data: bytes) -> list:
        """Decoded, acceptable messages of one datagram (or stream read); everything else is
        counted and dropped."""
        self.last_signed = 0
        self.counts["rx_datagrams"] += 1
        if self.stream:
            try:
                msgs = self.mav.parse_buffer(data) or []
            except Exception:  # robust parsing should not raise; never let a packet crash us
                self.counts["malformed"] += 1
                reset_parser(self.mav)
                return []
        else:
            msgs = self._frames(data)
        good = []
        for m in msgs:
            kind = m.get_type()
            if kind == "BAD_DATA":
                self.counts[drop_kind(getattr(m, "reason", ""))] += 1
            elif kind.startswith("UNKNOWN_"):
                self.counts["unknown_msgid"] += 1
            elif self.signed and not m.get_signed() and kind not in UNSIGNED_OK:
                flags = m.get_header().incompat_flags
                self.counts["bad_signature" if flags & SIGNED_FLAG else "unsigned"] += 1
            else:
                self.counts["rx_messages"] += 1
                good.append(m)
        self.last_signed = sum(1 for m in good if m.get_signed()) if self.signed else 0
        return good

    def _frames(self, data: bytes) -> list:
        """The messages of one datagram, split by their headers and decoded frame by frame
        (CRC, signature, payload) without pymavlink's byte-by-byte parser (unsigned MAVLink 2
        frames by `mavswarm.fastdecode`, the rest by pymavlink's decode); junk before a frame
        is counted `not_mavlink` once, a frame cut short `truncated`."""
        out = []
        n = len(data)
        i = 0
        decode = self.mav.decode
        fast = not self.signed  # a signed link verifies every frame's signature (pymavlink)
        while i < n:
            header = frame_header(data, i)
            if header is None:
                if data[i] in (MAGIC_V2, MAGIC_V1):
                    self.counts["truncated"] += 1
                    break
                self.counts["not_mavlink"] += 1
                i = _next_magic(data, i)
                continue
            size = header[0]
            if i + size > n:
                self.counts["truncated"] += 1
                break
            m = NOT_FAST
            if fast and data[i] == MAGIC_V2 and not data[i + 2]:  # unsigned v2: fast decoder
                m = decode_frame(data, i, size, header[3])
                if m is BAD_CRC:
                    self.counts["bad_crc"] += 1
                    i += size
                    continue
            try:
                out.append(decode(bytearray(data[i:i + size])) if m is NOT_FAST else m)
            except Exception as exc:  # MAVError and friends: bad CRC, signature, layout
                self.counts[drop_kind(str(getattr(exc, "message", exc)))] += 1
            i += size
        return out

    def pack(self, msg: mavlink2.MAVLink_message, seq: int) -> bytes:
        """Frame `msg` with sequence number `seq` (signed if the link has a key)."""
        self.mav.seq = seq & 0xFF
        return msg.pack(self.mav)


# ---- batch encoding --------------------------------------------------------------------
_NP_CODE = {"B": "u1", "b": "i1", "H": "<u2", "h": "<i2", "I": "<u4", "i": "<i4",
            "Q": "<u8", "q": "<i8", "f": "<f4", "d": "<f8", "c": "S1"}


def _crc_table() -> np.ndarray:
    table = np.zeros(256, dtype=np.uint16)
    for b in range(256):
        tmp = b & 0xFF
        tmp ^= (tmp << 4) & 0xFF
        table[b] = ((tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return table


_CRC_TABLE = _crc_table()


def crc16_rows(data: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """CRC-16/MCRF4XX of each row of `data` (n, W) uint8 over its first `lengths[r]` bytes
    (the numpy reference of what `BatchEncoder` computes with fastcrc)."""
    crc = np.full(data.shape[0], 0xFFFF, dtype=np.uint16)
    for j in range(data.shape[1]):
        nxt = (crc >> 8) ^ _CRC_TABLE[(crc ^ data[:, j]) & 0xFF]
        crc = np.where(j < lengths, nxt, crc)
    return crc


class BatchEncoder:
    """Frame one message class for many senders at once (unsigned MAVLink 2)."""

    def __init__(self, msg_cls: type) -> None:
        self.msg_cls = msg_cls
        tokens = re.findall(r"(\d*)([a-zA-Z])", msg_cls.unpacker.format.lstrip("<"))
        fields = []
        for name, (count, code) in zip(msg_cls.ordered_fieldnames, tokens, strict=True):
            k = int(count) if count else 1
            if code == "s":
                fields.append((name, f"S{k}"))
            elif k > 1:
                fields.append((name, _NP_CODE[code], (k,)))
            else:
                fields.append((name, _NP_CODE[code]))
        self.dtype = np.dtype(fields)
        self.size = self.dtype.itemsize
        self.msg_id = int(msg_cls.id)
        self.crc_extra = int(msg_cls.crc_extra)

    def encode(self, values: dict, sysid: np.ndarray, seq: np.ndarray, compid: int = 1) -> list:
        """Frames (list of bytes), one per row; `values` maps field name -> scalar or (n,...)."""
        n = len(sysid)
        rec = np.zeros(n, dtype=self.dtype)
        for name, v in values.items():
            rec[name] = v
        payload = rec.view(np.uint8).reshape(n, self.size)
        nz = payload != 0
        plen = np.where(nz.any(axis=1), self.size - np.argmax(nz[:, ::-1], axis=1), 1)
        w = 10 + self.size + 2
        out = np.zeros((n, w), dtype=np.uint8)
        out[:, 0] = MAGIC_V2
        out[:, 1] = plen
        out[:, 4] = seq
        out[:, 5] = sysid
        out[:, 6] = compid
        out[:, 7] = self.msg_id & 0xFF
        out[:, 8] = (self.msg_id >> 8) & 0xFF
        out[:, 9] = self.msg_id >> 16
        out[:, 10:10 + self.size] = payload
        buf = out.tobytes()
        extra = bytes([self.crc_extra])
        frames = []
        for r, p in enumerate(plen.tolist()):
            body = buf[r * w:r * w + 10 + p]
            frames.append(body + mcrf4xx(body[1:] + extra, 0xFFFF).to_bytes(2, "little"))
        return frames
