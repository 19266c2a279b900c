"""The fast frame decoder builds the same message objects pymavlink's decode does."""

from __future__ import annotations

import random

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mavswarm.fastdecode import BAD_CRC, NOT_FAST, decode_frame, fast_ids

_RANGES = {"B": (0, 255), "b": (-128, 127), "H": (0, 65535), "h": (-32768, 32767),
           "I": (0, 2**32 - 1), "i": (-2**31, 2**31 - 1), "Q": (0, 2**64 - 1),
           "q": (-2**63, 2**63 - 1)}


def _random_message(cls: type, rnd: random.Random) -> mavlink2.MAVLink_message:
    """An instance of `cls` with random field values (some zero, to exercise truncation)."""
    fmt = dict(zip(cls.ordered_fieldnames,
                   __import__("re").findall(r"\d*[a-zA-Z]", cls.unpacker.format.lstrip("<")),
                   strict=True))
    args = []
    for name in cls.fieldnames:
        code = fmt[name]
        zero = rnd.random() < 0.3
        if code.endswith("s"):
            k = int(code[:-1])
            args.append(b"" if zero else bytes(rnd.randrange(97, 123)
                                               for _ in range(rnd.randrange(1, k + 1))))
        elif code in ("f", "d"):
            args.append(0.0 if zero else rnd.uniform(-1e6, 1e6))
        elif code == "c":
            args.append(b"\x00" if zero else b"x")
        else:
            lo, hi = _RANGES[code]
            args.append(0 if zero else rnd.randint(lo, hi))
    return cls(*args)


def _same(a: mavlink2.MAVLink_message, b: mavlink2.MAVLink_message) -> None:
    assert type(a) is type(b)
    assert a.get_type() == b.get_type()
    assert bytes(a.get_msgbuf()) == bytes(b.get_msgbuf())
    assert a.get_payload() == b.get_payload() and a.get_crc() == b.get_crc()
    assert vars(a.get_header()) == vars(b.get_header())
    assert (a.get_srcSystem(), a.get_srcComponent(), a.get_seq()) == \
        (b.get_srcSystem(), b.get_srcComponent(), b.get_seq())
    for name in a.get_fieldnames():
        assert getattr(a, name) == pytest.approx(getattr(b, name), nan_ok=True), name
    assert a.to_dict() == pytest.approx(b.to_dict(), nan_ok=True)
    da, db = dict(vars(a)), dict(vars(b))  # every attribute, the raw string bytes too
    da["_header"], db["_header"] = vars(da["_header"]), vars(db["_header"])
    assert da == db


def test_every_array_free_message_decodes_like_pymavlink() -> None:
    rnd = random.Random(11)
    ids = sorted(fast_ids())
    assert mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT in ids
    assert mavlink2.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT in ids
    assert mavlink2.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT in ids
    src = mavlink2.MAVLink(None, 7, 1)
    ref = mavlink2.MAVLink(None, 255, 190)
    for mid in ids:
        cls = mavlink2.mavlink_map[mid]
        for _ in range(5):
            frame = bytes(_random_message(cls, rnd).pack(src))
            src.seq = (src.seq + 1) % 256
            size = len(frame)
            data = b"\xfd\x01junk" + frame + b"tail"  # the frame inside a longer datagram
            fast = decode_frame(data, 6, size, mid)
            _same(fast, ref.decode(bytearray(frame)))


def test_bad_crc_and_messages_left_to_pymavlink() -> None:
    src = mavlink2.MAVLink(None, 7, 1)
    frame = bytearray(mavlink2.MAVLink_global_position_int_message(
        1, 2, 3, 4, 5, 6, 7, 8, 9).pack(src))
    frame[12] ^= 0x40  # one payload bit flipped
    assert decode_frame(bytes(frame), 0, len(frame), 33) is BAD_CRC
    # arrays (GPS_STATUS has uint8_t[20] fields) and unknown ids go the slow way
    assert mavlink2.MAVLINK_MSG_ID_GPS_STATUS not in fast_ids()
    assert decode_frame(bytes(frame), 0, len(frame), mavlink2.MAVLINK_MSG_ID_GPS_STATUS) \
        == NOT_FAST
    assert decode_frame(bytes(frame), 0, len(frame), 60000) == NOT_FAST

