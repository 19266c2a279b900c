"""MAVLink 2 on the wire: a per-link codec that classifies bad input, and a batch encoder.

`Link` wraps one pymavlink `MAVLink` object (generated `common` dialect) per vehicle link:
it parses one UDP datagram at a time (parser state reset at each datagram boundary), sorts
what it finds into decoded messages and counted kinds of bad input, and packs replies with the
link's sequence number and, if a key is set, MAVLink 2 signing.

`BatchEncoder` frames the same message type for many vehicles at once with numpy, byte-for-byte
what pymavlink's `pack` produces (trailing-zero payload truncation, CRC-16/MCRF4XX with
crc_extra); the fleet uses it for unsigned telemetry streams, which is what makes a thousand
vehicles cheap. Signed links use pymavlink's packing.
"""

from __future__ import annotations

import re
from collections import Counter

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from mavswarm.signing import enable_signing

try:  # pymavlink depends on fastcrc; keep a numpy fallback all the same
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:  # pragma: no cover
    _mcrf4xx = None

SIGNED_FLAG = 0x01
_NP_CODE = {"B": "u1", "b": "i1", "H": "<u2", "h": "<i2", "I": "<u4", "i": "<i4",
            "Q": "<u8", "q": "<i8", "f": "<f4", "d": "<f8", "c": "S1"}
_UNSIGNED_OK = {"HEARTBEAT", "RADIO_STATUS"}


def _crc_table() -> np.ndarray:
    table = np.zeros(256, dtype=np.uint16)
    for b in range(256):
        tmp = b & 0xFF
        tmp ^= (tmp << 4) & 0xFF
        table[b] = ((tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return table


_CRC_TABLE = _crc_table()


def crc16_rows(data: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """CRC-16/MCRF4XX of each row of `data` (n, W) uint8 over its first `lengths[r]` bytes."""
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
        out[:, 0] = 253
        out[:, 1] = plen
        out[:, 4] = seq
        out[:, 5] = sysid
        out[:, 6] = compid
        out[:, 7] = self.msg_id & 0xFF
        out[:, 8] = (self.msg_id >> 8) & 0xFF
        out[:, 9] = self.msg_id >> 16
        out[:, 10:10 + self.size] = payload
        rows = np.arange(n)
        if _mcrf4xx is not None:
            return self._finish_fast(out, plen)
        out[rows, 10 + plen] = self.crc_extra  # payload is zero past plen
        crc = crc16_rows(out[:, 1:], 9 + plen + 1)
        out[rows, 10 + plen] = crc & 0xFF
        out[rows, 11 + plen] = crc >> 8
        buf = out.tobytes()
        ends = (rows * w + 12 + plen).tolist()
        return [buf[r * w:e] for r, e in enumerate(ends)]

    def _finish_fast(self, out: np.ndarray, plen: np.ndarray) -> list:
        w = out.shape[1]
        buf = out.tobytes()
        extra = bytes([self.crc_extra])
        frames = []
        for r, p in enumerate(plen.tolist()):
            body = buf[r * w:r * w + 10 + p]
            frames.append(body + _mcrf4xx(body[1:] + extra, 0xFFFF).to_bytes(2, "little"))
        return frames


def _classify(bad: mavlink.MAVLink_message) -> str:
    return _kind(getattr(bad, "reason", ""))


def _kind(reason: str) -> str:
    if reason == "Bad prefix":
        return "not_mavlink"
    if "CRC" in reason:
        return "bad_crc"
    if "signature" in reason:
        return "bad_signature"
    return "malformed"


class Link:
    """One vehicle's MAVLink codec: parse datagrams, count bad input, pack replies."""

    def __init__(self, sysid: int, compid: int = 1, signing_key: bytes | None = None,
                 stream: bool = False) -> None:
        self.stream = stream  # a byte stream (TCP): the parser keeps state between reads
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.counts: Counter = Counter()
        self.signed = signing_key is not None
        self.last_signed = 0  # correctly signed messages in the last datagram
        if signing_key is not None:  # unsigned input is let through and checked per message
            enable_signing(self.mav, signing_key, accept_unsigned=True)

    def _reset(self) -> None:
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self.mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        self.mav.have_prefix_error = False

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
                self._reset()
                return []
        else:
            msgs = self._frames(data)
        good = []
        for m in msgs:
            kind = m.get_type()
            if kind == "BAD_DATA":
                self.counts[_classify(m)] += 1
            elif kind.startswith("UNKNOWN_"):
                self.counts["unknown_msgid"] += 1
            elif self.signed and not m.get_signed() and kind not in _UNSIGNED_OK:
                flags = m.get_header().incompat_flags
                self.counts["bad_signature" if flags & SIGNED_FLAG else "unsigned"] += 1
            else:
                self.counts["rx_messages"] += 1
                good.append(m)
        self.last_signed = sum(1 for m in good if m.get_signed()) if self.signed else 0
        return good

    def _frames(self, data: bytes) -> list:
        """The messages of one datagram, split by their headers and decoded frame by frame
        (CRC, signature, payload) without pymavlink's byte-by-byte parser; junk before a frame
        is counted `not_mavlink` once, a frame cut short `truncated`."""
        out = []
        n = len(data)
        i = 0
        decode = self.mav.decode
        while i < n:
            magic = data[i]
            if magic == 0xFD and i + 10 <= n:
                size = 12 + data[i + 1] + (13 if data[i + 2] & SIGNED_FLAG else 0)
            elif magic == 0xFE and i + 6 <= n:
                size = 8 + data[i + 1]
            elif magic in (0xFD, 0xFE):
                self.counts["truncated"] += 1
                break
            else:
                j = i + 1
                while j < n and data[j] not in (0xFD, 0xFE):
                    j += 1
                self.counts["not_mavlink"] += 1
                i = j
                continue
            if i + size > n:
                self.counts["truncated"] += 1
                break
            try:
                out.append(decode(bytearray(data[i:i + size])))
            except Exception as exc:  # MAVError and friends: bad CRC, signature, layout
                self.counts[_kind(str(getattr(exc, "message", exc)))] += 1
            i += size
        return out

    def pack(self, msg: mavlink.MAVLink_message, seq: int) -> bytes:
        """Frame `msg` with sequence number `seq` (signed if the link has a key)."""
        self.mav.seq = seq & 0xFF
        return msg.pack(self.mav)
