"""Fuzz: 100,000 random and mutated datagrams at a flying vehicle; it keeps flying and counts them.

The datagrams (fixed seed) mix pure noise, valid frames with 1-3 flipped bytes, truncated and
garbage-extended frames, MAVLink 1 frames, well-framed unknown message ids, commands for another
system id and out-of-range PARAM_SETs. They are paced so the kernel never drops one, which lets the
test require that every datagram was counted.
"""

from __future__ import annotations

import math
import struct
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink
from pymavlink.dialects.v20.common import x25crc

from mavswarm.geodesy import ne_to_latlon
from sim_backend.client import MavClient
from sim_backend.fleet import Fleet, FleetConfig

pytestmark = pytest.mark.timeout(240)
TOTAL = 100_000
NAN = math.nan


def seed_frames() -> list[bytes]:
    gcs = mavlink.MAVLink(None, 245, 190)
    msgs = [
        mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3),
        mavlink.MAVLink_command_long_message(1, 1, 512, 0, 33, *[NAN] * 6),
        mavlink.MAVLink_param_request_read_message(1, 1, b"MPC_XY_CRUISE", -1),
        mavlink.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 1, 0x9F8, 1, 2, -3, 0, 0, 0, 0, 0, 0, 0, 0),
        mavlink.MAVLink_mission_request_list_message(1, 1, 0),
        mavlink.MAVLink_command_long_message(1, 1, 511, 0, 33, 100000, *[NAN] * 5),
    ]
    return [m.pack(gcs) for m in msgs]


def hostile_frames() -> list[bytes]:
    """Valid frames that must be rejected or ignored: wrong target, bad params, unknown ids."""
    gcs = mavlink.MAVLink(None, 245, 190)
    out = [
        mavlink.MAVLink_command_long_message(9, 1, 400, 0, 0, 21196, *[NAN] * 5).pack(gcs),
        mavlink.MAVLink_param_set_message(1, 1, b"MPC_XY_CRUISE", 1e9, 9).pack(gcs),
        mavlink.MAVLink_param_set_message(1, 1, b"NOT_A_PARAM", 1.0, 9).pack(gcs),
    ]
    header = struct.pack("<BBBBBBBHB", 253, 4, 0, 0, 0, 245, 190, 0x4242, 0x01)
    body = header + b"\x01\x02\x03\x04"
    out.append(body + struct.pack("<H", x25crc(body[1:]).crc))  # unknown msg id 0x14242
    v1 = mavlink.MAVLink(None, 245, 190)
    out.append(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(v1, force_mavlink1=True))
    return out


def datagrams(rng: np.random.Generator) -> list[bytes]:
    seeds, hostile = seed_frames(), hostile_frames()
    out: list[bytes] = []
    for k in range(TOTAL):
        kind = k % 6
        if kind == 0:  # pure noise, sometimes starting with a MAVLink marker
            d = rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes()
            if k % 12 == 0:
                d = bytes([253]) + d
        elif kind == 5:
            d = hostile[(k // 6) % len(hostile)]
        else:
            f = bytearray(seeds[int(rng.integers(len(seeds)))])
            if kind in (1, 2):  # flip 1-3 bytes
                for pos in rng.integers(0, len(f), int(rng.integers(1, 4))):
                    f[pos] ^= int(rng.integers(1, 256))
            elif kind == 3:  # truncate
                f = f[: int(rng.integers(1, len(f)))]
            else:  # valid frame followed by garbage
                f += rng.integers(0, 256, int(rng.integers(1, 40)), dtype=np.uint8).tobytes()
            d = bytes(f)
        out.append(d)
    return out


def test_fuzz_100k_datagrams_while_flying() -> None:
    cfg = FleetConfig(count=1, listen_ports=[0], send_ports=[None], speed_factor=2.0, seed=3)
    grams = datagrams(np.random.default_rng(2024))
    with Fleet(cfg) as fleet, MavClient(fleet.endpoint(0)) as c:
        c.heartbeat()
        assert c.command(400, 1).result == 0
        assert c.command(22).result == 0
        end = time.monotonic() + 10
        while fleet.state(0)["mode"] != "AUTO.LOITER" and time.monotonic() < end:
            time.sleep(0.05)
        lat, lon = ne_to_latlon(60.0, 80.0, cfg.origin)
        assert c.command(192, -1, 0, 0, NAN, float(lat), float(lon), cfg.origin[2] + 4).result == 0
        before = fleet.counters(0)
        pos0 = fleet.state(0)["pos_ne_m"]
        sent = 0
        for start in range(0, TOTAL, 200):  # well below the socket buffer: no kernel drops
            for d in grams[start:start + 200]:
                c.send_raw(d)
            sent += len(grams[start:start + 200])
            deadline = time.monotonic() + 10
            while fleet.counters(0)["rx_datagrams"] - before["rx_datagrams"] < sent - 100:
                assert time.monotonic() < deadline, "vehicle stopped consuming datagrams"
                time.sleep(0.002)
        deadline = time.monotonic() + 20
        while fleet.counters(0)["rx_datagrams"] - before["rx_datagrams"] < TOTAL:
            assert time.monotonic() < deadline, ("not every datagram was counted",
                                                 fleet.counters(0)["rx_datagrams"])
            time.sleep(0.02)
        after = fleet.counters(0)
        delta = {k: after.get(k, 0) - before.get(k, 0) for k in after}
        assert delta["rx_datagrams"] == TOTAL
        for kind in ("not_mavlink", "bad_crc", "truncated", "unknown_msgid", "wrong_target",
                     "bad_param", "rx_messages"):
            assert delta.get(kind, 0) > 500, (kind, delta)
        assert after.get("handler_error", 0) == 0
        st = fleet.state(0)
        assert st["armed"] and st["mode"] == "AUTO.LOITER" and st["height_m"] > 3.0
        assert st["pos_ne_m"] != pos0  # it kept flying during the fuzz
        assert c.command(512, 242).result == 0  # still answers
        end = time.monotonic() + 30
        while math.dist(fleet.state(0)["pos_ne_m"], (60.0, 80.0)) > 0.5:
            assert time.monotonic() < end, "did not reach the reposition target"
            time.sleep(0.1)
