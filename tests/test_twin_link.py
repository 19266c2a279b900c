"""Twin codec, command handshake and tlog: pure, no sockets."""

from __future__ import annotations

import math
import random

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from mavswarm.twin.commands import CommandQueue, result_name
from mavswarm.twin.link import RX, TX, Link, Traffic
from mavswarm.twin.tlog import TlogWriter, read_tlog

KEY = bytes(range(32))


def vehicle_codec(sysid: int = 1, key: bytes | None = None) -> Link:
    return Link(expected_sysid=None, src_system=sysid, src_component=1, signing_key=key)


def heartbeat() -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3)


def test_counts_per_direction_type_and_bytes():
    shared = Traffic()
    server = Link(expected_sysid=1, shared=shared)
    vehicle = vehicle_codec()
    frame = vehicle.pack(heartbeat())
    msgs = server.receive(frame)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"]
    out = server.pack(mavlink2.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    assert server.traffic.msgs[(RX, "HEARTBEAT")] == [1, len(frame)]
    assert server.traffic.msgs[(TX, "COMMAND_LONG")] == [1, len(out)]
    assert shared.total(RX) == (1, len(frame)) and shared.total(TX) == (1, len(out))


def test_garbage_bad_crc_and_foreign_sysid_are_counted_never_raised():
    server = Link(expected_sysid=1)
    good = vehicle_codec().pack(heartbeat())
    foreign = vehicle_codec(sysid=7).pack(heartbeat())
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    rng = random.Random(1)
    for _ in range(2000):
        junk = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 80)))
        if rng.random() < 0.3:  # mutate a real frame
            junk = bytearray(good)
            junk[rng.randrange(len(junk))] = rng.randrange(256)
            junk = bytes(junk)
        server.receive(junk)
    assert server.receive(bytes(bad_crc)) == []
    assert server.receive(foreign) == []
    assert [m.get_type() for m in server.receive(good)] == ["HEARTBEAT"]
    drops = server.traffic.drops
    assert drops["foreign_sysid"] >= 1 and drops["bad_crc"] >= 1
    assert sum(drops.values()) >= 1000


def test_signing_accepts_signed_drops_unsigned_and_wrong_key():
    server = Link(expected_sysid=1, signing_key=KEY)
    signed = vehicle_codec(key=KEY).pack(heartbeat())
    assert len(server.receive(signed)) == 1
    assert server.receive(vehicle_codec().pack(heartbeat())) == []
    assert server.receive(vehicle_codec(key=bytes(32)).pack(heartbeat())) == []
    assert server.traffic.drops["bad_signature"] == 2
    out = server.pack(heartbeat())
    assert out[2] & 1  # the server signs what it sends
    assert len(vehicle_codec(key=KEY).receive(out)) == 1


def test_command_retry_then_ack_and_rejection_reported():
    q = CommandQueue(target_system=1, retry_s=0.5, attempts=3)
    results = []
    q.push(400, (1,), lambda r, t: results.append(r))
    assert [m.command for m in q.poll(0.0)] == [400]
    assert q.poll(0.2) == []
    resend = q.poll(0.6)
    assert len(resend) == 1 and resend[0].confirmation == 1 and math.isnan(resend[0].param2)
    q.on_ack(mavlink2.MAVLink_command_ack_message(400, 1), 0.7)  # TEMPORARILY_REJECTED
    assert results == ["TEMPORARILY_REJECTED"] and not q.busy
    assert q.log[-1].attempts == 2 and q.log[-1].result == "TEMPORARILY_REJECTED"
    q.push(176, (1, 6, 0), lambda r, t: results.append(r))
    sent_at = [t for t in (1.0, 1.6, 2.2, 2.8, 3.4, 4.0) if q.poll(t)]
    assert sent_at == [1.0, 1.6, 2.8]  # resends back off: 0.5 s, then 0.75 s, ...
    assert results[-1] == "TIMEOUT" and q.log[-1].attempts == 3
    assert result_name(4) == "FAILED"


def test_retry_timeout_adapts_to_a_slow_link_and_karn_ignores_resent_commands():
    """A vehicle that answers every command 1.2 s late is not resent to once its ACK round
    trip is known; the first command (no sample yet) is resent at retry_s, and its ACK (after
    a resend: ambiguous) does not teach the queue anything."""
    q = CommandQueue(target_system=1, retry_s=0.5, attempts=6)
    q.push(400, (1,))
    sends = [t for t in (0.0, 0.6, 1.2) if q.poll(t)]
    assert sends == [0.0, 0.6] and q.srtt_s is None
    q.on_ack(mavlink2.MAVLink_command_ack_message(400, 0), 1.2)
    assert q.srtt_s is None and q.rto_s == 0.5  # resent command: no RTT sample (Karn)
    for k in range(4):  # four commands answered 1.2 s after their only send
        t0 = 10.0 * (k + 1)
        q.push(511, (33, 1e5))
        assert len(q.poll(t0)) == 1
        if k > 0:
            assert q.poll(t0 + 1.0) == []  # the learned timeout covers the 1.2 s round trip
        q.on_ack(mavlink2.MAVLink_command_ack_message(511, 0), t0 + 1.2)
    assert q.srtt_s == pytest.approx(1.2) and 1.2 <= q.rto_s <= 5.0
    assert q.resends == 1  # only the very first command's resend
    fast = CommandQueue(target_system=1, retry_s=0.5)
    fast.push(400, (1,))
    fast.poll(0.0)
    fast.on_ack(mavlink2.MAVLink_command_ack_message(400, 0), 0.01)
    assert fast.rto_s == 0.5  # never below retry_s


def test_tlog_is_readable_by_pymavlink(tmp_path):
    path = tmp_path / "run.tlog"
    tlog = TlogWriter(path)
    server = Link(expected_sysid=1, on_frame=tlog.on_frame)
    vehicle = vehicle_codec()
    for k in range(5):
        server.receive(vehicle.pack(mavlink2.MAVLink_global_position_int_message(
            k, 473977425, 85455924, 489000, 10000, 0, 0, 0, 0)))
    server.pack(heartbeat())
    tlog.close()
    assert len(read_tlog(path)) == 6
    mlog = mavutil.mavlink_connection(str(path))
    types = []
    while (m := mlog.recv_match()) is not None:
        types.append(m.get_type())
        assert m._timestamp > 1.6e9
    mlog.close()
    assert types.count("GLOBAL_POSITION_INT") == 5 and "HEARTBEAT" in types
