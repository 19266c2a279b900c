"""Transports and link routing: URL parsing, shared links demultiplexed by sysid, TCP, serial."""

from __future__ import annotations

import asyncio
import os
import pty
import socket

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mavswarm.twin.fleet_io import FleetIO
from mavswarm.twin.link import RX, Link, Traffic
from mavswarm.twin.transport import Endpoint, parse_url
from tests.conftest import free_port


def hb_from(sysid: int) -> bytes:
    return Link(src_system=sysid, src_component=1).pack(
        mavlink2.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3))


def test_parse_urls_pymavlink_and_mavsdk_forms():
    assert parse_url("udpin:0.0.0.0:14540") == Endpoint("udpin", "0.0.0.0", 14540)
    assert parse_url("udp:127.0.0.1:14541").kind == "udpin"
    assert parse_url("udpin:127.0.0.1:14540?peer=127.0.0.1:14580").peer == ("127.0.0.1", 14580)
    assert parse_url("udpout:127.0.0.1:14590") == Endpoint("udpout", "127.0.0.1", 14590)
    assert parse_url("tcp:localhost:5760") == Endpoint("tcp", "127.0.0.1", 5760)
    assert parse_url("/dev/ttyUSB0,57600") == Endpoint("serial", device="/dev/ttyUSB0", baud=57600)
    assert parse_url("serial:/dev/ttyACM0:115200").baud == 115200
    # MAVSDK forms name the same endpoints
    assert parse_url("udpin://127.0.0.1:14540") == parse_url("udpin:127.0.0.1:14540")
    assert parse_url("udpin://:14540") == Endpoint("udpin", "0.0.0.0", 14540)
    assert parse_url("udpout://127.0.0.1:14580") == parse_url("udpout:127.0.0.1:14580")
    assert parse_url("tcpout://127.0.0.1:5760") == Endpoint("tcp", "127.0.0.1", 5760)
    assert parse_url("tcp://127.0.0.1:5760") == Endpoint("tcp", "127.0.0.1", 5760)
    assert parse_url("tcpin://0.0.0.0:5760") == Endpoint("tcpin", "0.0.0.0", 5760)
    assert parse_url("tcpin:127.0.0.1:5761").kind == "tcpin"
    assert parse_url("serial:///dev/ttyUSB0:57600") == Endpoint("serial", device="/dev/ttyUSB0",
                                                               baud=57600)
    for bad in ("udpin:14540", "bogus:1:2", "udpin:h:99999", "udpin:h:1?x=1", "/dev/tty,fast",
                "udpin://nowhere.example:14540", "udpout:127.0.0.1:0", "udpout::14540",
                "tcpout://:5760", "serial://ttyUSB0:57600", "http://127.0.0.1:80",
                "udpout:127.0.0.1:1?peer=127.0.0.1:2", "udp://256.1.1.1:14540"):
        with pytest.raises(ValueError, match="bad link URL") as err:
            parse_url(bad)
        assert repr(bad) in str(err.value)  # the error names the URL


async def _collect(io: FleetIO, sends, until) -> None:
    await io.open()
    try:
        for send in sends:
            send()
        for _ in range(200):
            if until():
                return
            await asyncio.sleep(0.01)
    finally:
        io.close()


@pytest.mark.timeout(30)
def test_shared_udp_link_is_demultiplexed_by_sysid():
    """One router address carries sysids 1..3 (and a stray sysid 9)."""
    port = free_port()
    got: dict[int, list[int]] = {}
    url = f"udpin:127.0.0.1:{port}"
    io = FleetIO([(url, None), (url, None), (url, None)],
                 lambda i, m: got.setdefault(i, []).append(m.get_srcSystem()),
                 round_traffic=Traffic())
    router = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        frames = [hb_from(s) for s in (1, 2, 3, 9, 2)]
        asyncio.run(_collect(io, [lambda: [router.sendto(f, ("127.0.0.1", port))
                                           for f in frames]],
                             lambda: sum(map(len, got.values())) >= 4))
    finally:
        router.close()
    assert got == {0: [1], 1: [2, 2], 2: [3]}
    assert io.link_traffic[0].drops == {"foreign_sysid": 1}
    assert io.channels[1].traffic.msgs[(RX, "HEARTBEAT")][0] == 2


@pytest.mark.timeout(30)
def test_tcp_link():
    async def main() -> list[int]:
        got: list[int] = []
        conns: list[asyncio.StreamWriter] = []

        async def serve(reader, writer):
            conns.append(writer)
            writer.write(hb_from(5) + hb_from(5))
            await writer.drain()
            await reader.read(1)  # the server's heartbeat arrives here

        server = await asyncio.start_server(serve, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        io = FleetIO([(f"tcp:127.0.0.1:{port}", 5)], lambda i, m: got.append(m.get_srcSystem()),
                     round_traffic=Traffic())
        await _collect(io, [], lambda: len(got) >= 2)
        for w in conns:
            w.close()
        server.close()
        await server.wait_closed()
        return got

    assert asyncio.run(main()) == [5, 5]


@pytest.mark.timeout(30)
def test_serial_link_over_a_pty():
    master, slave = pty.openpty()
    got: list[int] = []
    try:
        dev = os.ttyname(slave)
        io = FleetIO([(f"{dev},57600", 3)], lambda i, m: got.append(m.get_srcSystem()),
                     round_traffic=Traffic())
        frame = hb_from(3)
        # a stream link keeps partial frames: split one frame across two writes
        sends = [lambda: os.write(master, frame[:7]), lambda: os.write(master, frame[7:] + frame)]

        async def main():
            await io.open()
            try:
                io.channels[0].send(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
                for s in sends:
                    s()
                    await asyncio.sleep(0.05)
                for _ in range(100):
                    if len(got) >= 2:
                        break
                    await asyncio.sleep(0.01)
            finally:
                io.close()

        asyncio.run(main())
        echoed = os.read(master, 1024)
    finally:
        os.close(master)
        os.close(slave)
    assert got == [3, 3]
    assert echoed[0] == 0xFD  # the server's frame went out over the device


@pytest.mark.timeout(30)
def test_tcpin_link_serves_the_first_client():
    port = free_port()

    async def main() -> tuple[list[int], bytes]:
        got: list[int] = []
        io = FleetIO([(f"tcpin:127.0.0.1:{port}", 4)], lambda i, m: got.append(m.get_srcSystem()),
                     round_traffic=Traffic())
        await io.open()
        try:
            reader, writer = await asyncio.open_connection("127.0.0.1", port)
            writer.write(hb_from(4) + hb_from(4))
            await writer.drain()
            for _ in range(200):
                if len(got) >= 2:
                    break
                await asyncio.sleep(0.01)
            io.channels[0].send(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
            echoed = await asyncio.wait_for(reader.read(64), 5)
            writer.close()
        finally:
            io.close()
        return got, echoed

    got, echoed = asyncio.run(main())
    assert got == [4, 4] and echoed[0] == 0xFD
