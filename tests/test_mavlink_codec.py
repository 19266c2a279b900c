"""The one MAVLink codec of both sides (mavswarm.mavlink_codec): framing, bad-input kinds,
signing; the twin's Link and the emulator's Codec name the same bad input alike."""

from __future__ import annotations

import random

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mavswarm.mavlink_codec import (
    BAD_INPUT_KINDS,
    Codec,
    StreamFramer,
    frame_header,
    header_crc_ok,
    msgid_of,
    new_mav,
    split_datagram,
)
from mavswarm.twin.link import Link

KEY = bytes(range(32))


def frames(n: int = 6, key: bytes | None = None) -> list[bytes]:
    mav = new_mav(7, 1, key)
    out = []
    for k in range(n):
        m = (mavlink2.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3) if k % 2 else
             mavlink2.MAVLink_global_position_int_message(k, 1, 2, 3, 4, 5, 6, 7, 8))
        out.append(m.pack(mav))
    return out


def test_headers_split_and_stream_framing_agree_with_pymavlink():
    fs = frames() + frames(2, KEY)  # signed frames carry 13 more bytes
    for f in fs:
        size, sysid, compid, msgid = frame_header(f, 0)
        m = new_mav(accept_unsigned=True).decode(bytearray(f))
        assert (size, sysid, compid, msgid) == (len(f), 7, 1, m.get_msgId())
        assert msgid_of(f) == m.get_msgId()
    gram = b"".join(fs)
    assert split_datagram(gram) == fs
    assert split_datagram(b"\x01\x02" + fs[0] + fs[1][:5]) == [b"\x01\x02", fs[0], fs[1][:5]]
    framer, got = StreamFramer(), []
    for k in range(0, len(gram), 7):
        got += framer.feed(gram[k:k + 7])
    assert got == fs and not framer.buf
    assert frame_header(fs[0][:9], 0) is None and msgid_of(b"") == -1


def test_header_crc_check_without_decoding():
    f = frames(1)[0]
    size, _, _, msgid = frame_header(f, 0)
    assert header_crc_ok(f, f[0], size, msgid) is True
    bad = bytearray(f)
    bad[12] ^= 0x40
    assert header_crc_ok(bad, bad[0], size, msgid) is False
    assert header_crc_ok(f, f[0], size, 60000) is None  # an id the dialect lacks


@pytest.mark.parametrize("case,kind", [
    ("junk", "not_mavlink"), ("bad_crc", "bad_crc"), ("truncated", "truncated")])
def test_both_sides_name_the_same_bad_input_alike(case, kind):
    good = frames(1)[0]
    if case == "junk":
        gram = b"hello, this is not mavlink"
    elif case == "bad_crc":
        gram = good[:-1] + bytes([good[-1] ^ 0xFF])
    else:
        gram = good[:8]
    twin = Link(expected_sysid=7)  # decodes everything
    fast = Link(expected_sysid=7, decode=frozenset())  # counts every frame from its header
    emulator = Codec(1)
    assert twin.receive(gram) == [] and fast.receive(gram) == [] and emulator.parse(gram) == []
    for side in (twin.traffic.drops, fast.traffic.drops):
        assert dict(side) == {kind: 1}, (case, side)
    bad = {k: v for k, v in emulator.counts.items() if k in BAD_INPUT_KINDS}
    assert bad == {kind: 1}, (case, emulator.counts)


def test_signing_both_sides_accept_only_the_key():
    """A frame signed with another key is a bad signature on both sides; the emulator reads
    an unsigned or wrongly signed HEARTBEAT as PX4 does (it moves nothing), the twin not."""
    position, heartbeat = frames(2, KEY)
    other_position, other_heartbeat = frames(2, bytes(32))
    twin = Link(expected_sysid=7, signing_key=KEY)
    emulator = Codec(1, signing_key=KEY)
    for f in (position, heartbeat):
        assert len(twin.receive(f)) == 1 and len(emulator.parse(f)) == 1
        assert emulator.last_signed == 1
    assert twin.receive(other_position) == [] and emulator.parse(other_position) == []
    assert twin.traffic.drops == {"bad_signature": 1}
    assert emulator.counts["bad_signature"] == 1
    assert twin.receive(other_heartbeat) == []
    assert len(emulator.parse(other_heartbeat)) == 1 and emulator.last_signed == 0
    unsigned_position = frames(1)[0]
    assert twin.receive(unsigned_position) == [] and emulator.parse(unsigned_position) == []
    assert emulator.counts["unsigned"] == 1


def test_hostile_datagrams_never_raise_on_either_side():
    rng = random.Random(5)
    good = b"".join(frames())
    twin, fast, emulator = Link(expected_sysid=7), Link(decode=frozenset()), Codec(1)
    for _ in range(3000):
        g = bytearray(good[:rng.randrange(1, len(good))])
        for _ in range(rng.randrange(4)):
            g[rng.randrange(len(g))] = rng.randrange(256)
        twin.receive(bytes(g))
        fast.receive(bytes(g))
        emulator.parse(bytes(g))
    assert set(twin.traffic.drops) | set(fast.traffic.drops) <= set(BAD_INPUT_KINDS)
    assert sum(twin.traffic.drops.values()) > 1000
