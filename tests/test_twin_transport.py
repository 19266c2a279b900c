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


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.timeout(30)
def test_tcp_client_waits_for_a_late_server_and_reconnects_after_it_restarts():
    """A TCP vehicle link opened before anything listens (an ArduPilot SITL still starting)
    connects once the server listens; a server that sends nothing until it hears the twin is
    answered; when the server closes the connection mid-frame and restarts, the link
    reconnects, the stale half frame does not cost the new connection's first frame, and
    each step is noted for the vehicle."""
    port = _free_tcp_port()

    async def main() -> tuple[list[int], list[str], dict, int]:
        got: list[int] = []
        notes: list[str] = []
        io = FleetIO([(f"tcp:127.0.0.1:{port}", 5)], lambda i, m: got.append(m.get_srcSystem()),
                     round_traffic=Traffic(), on_link_note=lambda i, text: notes.append(text))
        first_heard = asyncio.Event()

        async def quiet_then_close(reader, writer):  # sends only after the twin's first frame
            await reader.read(1)
            first_heard.set()
            frame = hb_from(5)
            writer.write(frame + frame + frame[:7])  # two frames, then half of one
            await writer.drain()
            writer.close()

        async def chatty(reader, writer):
            writer.write(hb_from(5) * 3)
            await writer.drain()
            await reader.read(1 << 16)

        async def gcs_heartbeats():
            while True:
                io.channels[0].send(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
                await asyncio.sleep(0.1)

        await io.open()  # nothing listens yet: no error, the link keeps trying
        beat = asyncio.create_task(gcs_heartbeats())
        try:
            await asyncio.sleep(0.6)
            a = await asyncio.start_server(quiet_then_close, "127.0.0.1", port)
            await asyncio.wait_for(first_heard.wait(), 10)
            a.close()
            await a.wait_closed()
            for _ in range(500):
                if len(got) >= 2 and io.link_error(0):
                    break
                await asyncio.sleep(0.01)
            closed_error = io.link_error(0)
            await asyncio.sleep(0.5)  # restarted half a second later
            b = await asyncio.start_server(chatty, "127.0.0.1", port)
            for _ in range(1000):
                if len(got) >= 5:
                    break
                await asyncio.sleep(0.01)
            b.close()
        finally:
            beat.cancel()
            io.close()
        return got, notes, io.drops().drops, closed_error

    got, notes, drops, closed_error = asyncio.run(main())
    assert got == [5] * 5  # 2 from the first server, all 3 of the restarted one
    assert "closed by the peer" in closed_error
    assert notes[0].startswith(f"link connected (127.0.0.1:{port}, after ")
    assert notes[1] == "link closed: closed by the peer; reconnecting"
    assert notes[2].startswith(f"link connected (127.0.0.1:{port}")
    assert drops.get("tx_not_connected", 0) >= 3  # the GCS heartbeats while nobody listened
    assert "bad_crc" not in drops and "malformed" not in drops


@pytest.mark.timeout(30)
def test_tcp_client_that_never_connects_says_why():
    port = _free_tcp_port()

    async def main() -> str:
        io = FleetIO([(f"tcp:127.0.0.1:{port}", 5)], lambda i, m: None, round_traffic=Traffic())
        await io.open()
        try:
            await asyncio.sleep(0.4)
            return io.link_error(0)
        finally:
            io.close()

    assert asyncio.run(main()) == f"connection to 127.0.0.1:{port} refused"


@pytest.mark.timeout(30)
def test_tcpin_link_serves_the_next_client_once_the_first_has_gone():
    port = free_port()

    async def main() -> list[int]:
        got: list[int] = []
        io = FleetIO([(f"tcpin:127.0.0.1:{port}", 4)], lambda i, m: got.append(m.get_srcSystem()),
                     round_traffic=Traffic())
        await io.open()
        try:
            for k in (1, 2):
                _, writer = await asyncio.open_connection("127.0.0.1", port)
                writer.write(hb_from(4) * k)
                await writer.drain()
                for _ in range(300):
                    if len(got) >= k * (k + 1) // 2:
                        break
                    await asyncio.sleep(0.01)
                writer.close()
                await asyncio.sleep(0.1)
        finally:
            io.close()
        return got

    assert asyncio.run(main()) == [4, 4, 4]


@pytest.mark.timeout(30)
def test_batched_setpoints_are_pymavlink_frames_on_the_wire(monkeypatch):
    """`FleetIO.send_all` frames a round's setpoints with one BatchEncoder call: the datagrams
    each vehicle receives are byte for byte what pymavlink packs with that link's sequence
    numbers (a second setpoint to one vehicle in the same batch included), and counted."""
    n = 12
    rx = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
    for s in rx:
        s.bind(("127.0.0.1", 0))
        s.settimeout(5.0)
    io = FleetIO([(f"udpout:127.0.0.1:{s.getsockname()[1]}", i + 1) for i, s in enumerate(rx)],
                 lambda i, m: None, round_traffic=Traffic())

    def setpoint(i: int, k: int) -> mavlink2.MAVLink_message:
        return mavlink2.MAVLink_set_position_target_global_int_message(
            0, i + 1, 1, mavlink2.MAV_FRAME_GLOBAL_INT, 3576, 473977420 + 1000 * i - k,
            85455940 - 7 * i, 480.5 + i if i % 3 else 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
            0.0)

    msgs = [(i, setpoint(i, 0)) for i in range(n)] + [(3, setpoint(3, 1))]
    refs = [Link(src_system=255, src_component=190) for _ in range(n)]

    packed: list[str] = []  # what pymavlink itself packed through the links
    pack = Link.pack
    monkeypatch.setattr(Link, "pack", lambda self, m: packed.append(m.get_type()) or pack(self, m))

    async def main() -> tuple[int, list[str]]:
        await io.open()
        packed.clear()
        for ch in io.channels:
            assert (ch.link.mav.srcSystem, ch.link.mav.srcComponent) == (255, 190)
            ch.link.mav.seq = (250 + ch.index) % 256  # 255 -> 0 inside the batch
            refs[ch.index].mav.seq = (250 + ch.index) % 256
        return io.send_all(msgs), list(packed)

    try:
        nbytes, by_pymavlink = asyncio.run(main())
        want = [refs[i].pack(m) for i, m in msgs]
        got = {i: [] for i in range(n)}
        for i, _ in msgs:
            got[i].append(rx[i].recvfrom(2048)[0])
    finally:
        io.close()
        for s in rx:
            s.close()
    assert [f for i in range(n) for f in got[i]] == [
        f for i in range(n) for (j, _), f in zip(msgs, want, strict=True) if j == i]
    assert nbytes == sum(map(len, want))
    assert by_pymavlink == ["SET_POSITION_TARGET_GLOBAL_INT"]  # the 2nd one to vehicle 3
    assert io.channels[3].traffic.msgs[("tx", "SET_POSITION_TARGET_GLOBAL_INT")][0] == 2
    assert [ch.link.mav.seq for ch in io.channels] == [(251 + i + (i == 3)) % 256
                                                       for i in range(n)]
