"""Fast decoding of well-formed, unsigned MAVLink 2 frames into pymavlink message objects.

pymavlink's `MAVLink.decode` spends ~50 us per frame in generic bookkeeping; a live round of a
large swarm decodes hundreds of frames. `decode_frame` builds the same message object (same
class, field values, header, `get_msgbuf()`, `get_type()`) for an unsigned MAVLink 2 frame of
a message without array fields, in a few microseconds: header already split by the caller,
CRC-16/MCRF4XX with crc_extra checked by fastcrc, trailing-zero truncated payload padded,
one struct unpack, strings NUL-stripped as pymavlink does. Anything else (signed frames,
MAVLink 1, messages with arrays, unknown ids) is left to pymavlink (`decode_frame` returns
`NOT_FAST`); a frame whose CRC does not match returns `BAD_CRC`. Both the twin's ingest
(`twin.link`) and the emulator's (`mavlink_codec.Codec`) use it, so there is one fast path.
"""

from __future__ import annotations

import re

from fastcrc.crc16 import mcrf4xx
from pymavlink.dialects.v20 import common as mavlink2

NOT_FAST = object()  # decode_frame's answers other than a message
BAD_CRC = object()
_Header = mavlink2.MAVLink_header


def _plan(cls: type) -> tuple | None:
    """(crc_extra byte, struct, payload size, field order, field names, string fields,
    the constant part of the object's __dict__) of a message class, None if it has arrays."""
    if any(n != 1 for n in cls.lengths):
        return None
    unpacker = cls.unpacker
    ordered = tuple(cls.orders)
    codes = dict(zip(cls.ordered_fieldnames, re.findall(r"\d*[a-zA-Z]", unpacker.format[1:]),
                     strict=True))
    # char[n] fields: pymavlink keeps the raw bytes as `_<name>_raw` and the text as `<name>`
    strings = tuple((k, name) for k, name in enumerate(cls.fieldnames)
                    if codes[name].endswith("s"))
    base = {"_fieldnames": cls.fieldnames, "_type": cls.msgname, "_signed": False,
            "_link_id": None, "_instances": None, "_instance_field": cls.instance_field,
            "_instance_offset": cls.instance_offset}
    return (bytes((cls.crc_extra,)), unpacker, unpacker.size, ordered, tuple(cls.fieldnames),
            strings, base)


_PLANS: dict[int, tuple | None] = {mid: _plan(cls) for mid, cls in mavlink2.mavlink_map.items()}


def fast_ids() -> frozenset[int]:
    """Message ids `decode_frame` handles itself."""
    return frozenset(mid for mid, p in _PLANS.items() if p is not None)


def decode_frame(data: bytes, i: int, size: int, msgid: int):
    """The message in `data[i:i + size]`, an unsigned MAVLink 2 frame of `msgid` whose header
    the caller checked (magic 0xFD, incompat flags 0, `size` = 12 + payload length); or
    NOT_FAST (let pymavlink decode it) or BAD_CRC."""
    plan = _PLANS.get(msgid)
    if plan is None:
        return NOT_FAST
    extra, unpacker, csize, order, names, strings, base = plan
    end = i + size - 2
    if mcrf4xx(extra, mcrf4xx(data[i + 1:end], 0xFFFF)) != (data[end] | data[end + 1] << 8):
        return BAD_CRC
    payload = data[i + 10:end]
    plen = len(payload)
    if plen < csize:
        payload += bytes(csize - plen)
    elif plen > csize:
        payload = payload[:csize]
    t = unpacker.unpack(payload)
    cls = mavlink2.mavlink_map[msgid]
    m = cls.__new__(cls)
    d = m.__dict__
    d.update(base)
    vals = [t[o] for o in order]
    for k, name in strings:
        raw = vals[k].rstrip(b"\x00")
        d[f"_{name}_raw"] = raw
        vals[k] = raw.split(b"\x00", 1)[0].decode("ascii", errors="replace")
    d.update(zip(names, vals, strict=True))
    buf = bytearray(data[i:i + size])
    d["_msgbuf"] = buf
    d["_payload"] = buf[6:-2]
    d["_crc"] = data[end] | data[end + 1] << 8
    d["_header"] = _Header(msgid, 0, data[i + 3], data[i + 1], data[i + 4], data[i + 5],
                           data[i + 6])
    return m
