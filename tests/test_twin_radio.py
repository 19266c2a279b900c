"""The radio on the live wire (`mavswarm.twin.radio`): framing, seeded loss, latency, jitter,
decision accounting; over real UDP sockets on loopback where the transport is involved."""

from __future__ import annotations

import asyncio
import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mavswarm.mavlink_codec import StreamFramer, split_datagram
from mavswarm.mission import MissionError, parse_mission
from mavswarm.twin.radio import (
    DOWN,
    UP,
    Impairment,
    LinkRadio,
    RadioPlan,
    RadioTally,
    core_scheme,
    link_impairment,
    radio_plan,
)
from mavswarm.twin.server import run_mission
from mavswarm.twin.transport import Transport, parse_url

MAV = mavlink2.MAVLink(None, 1, 1)


_FRAMES: list[bytes] = []
_INDEX: dict[bytes, int] = {}


def frame(i: int = 0) -> bytes:
    """Real MAVLink 2 frame number i (a NAMED_VALUE_FLOAT carrying i), made once."""
    while len(_FRAMES) <= i:
        k = len(_FRAMES)
        f = mavlink2.MAVLink_named_value_float_message(k, b"SEQ", float(k)).pack(MAV)
        _FRAMES.append(f)
        _INDEX[f] = k
    return _FRAMES[i]


def setpoint(lat: int, target: int = 1) -> bytes:
    return mavlink2.MAVLink_set_position_target_global_int_message(
        0, target, 1, 5, 0x0FF8, lat, 85455940, 500.0, 0, 0, 0, 0, 0, 0, 0, 0).pack(MAV)


def seq_of(f: bytes) -> int:
    return _INDEX[bytes(f)]


def test_datagrams_and_streams_are_cut_into_whole_frames():
    frames = [frame(i) for i in range(5)]
    gram = b"".join(frames)
    assert split_datagram(gram) == frames
    assert split_datagram(b"\x00\x01" + frames[0] + frames[1][:7]) == [
        b"\x00\x01", frames[0], frames[1][:7]]  # junk and a truncated tail stay chunks
    framer = StreamFramer()
    got = []
    for b in gram:  # a stream delivered one byte at a time
        got += framer.feed(bytes([b]))
    assert got == frames and not framer.buf


def run_uplink(imp: Impairment, n: int, seed: int = 5, link: int = 0,
               spacing_s: float = 0.0) -> tuple[list[tuple[float, int]], RadioTally]:
    """Send n frames up through a radio; (arrival time, seq) of the delivered ones."""
    tally = RadioTally()
    radio = LinkRadio(imp, seed, link, [tally])
    got: list[tuple[float, int]] = []
    sent_at: dict[int, float] = {}

    async def main() -> None:
        loop = asyncio.get_running_loop()
        for i in range(n):
            sent_at[i] = loop.time()
            radio.uplink([frame(i)], lambda f: got.append((loop.time(), seq_of(f))))
            if spacing_s:
                await asyncio.sleep(spacing_s)
        await asyncio.sleep(imp.latency_s + imp.jitter_s + 0.1)
    asyncio.run(main())
    return [(t - sent_at[s], s) for t, s in got], tally


def test_loss_is_seeded_per_link_and_direction_and_has_the_configured_rate():
    imp = Impairment(loss=0.2)
    a, tally = run_uplink(imp, 5_000)
    lost = 5_000 - len(a)
    # binomial sd = sqrt(5000 * 0.2 * 0.8) = 28 frames: 1000 +- 150 is over 5 sd
    assert 850 <= lost <= 1_150
    assert tally.frames(UP, False) == (5_000, len(a), lost)
    b, _ = run_uplink(imp, 5_000)
    assert [s for _, s in a] == [s for _, s in b]  # same seed, same link: same fate
    c, _ = run_uplink(imp, 5_000, link=1)
    assert [s for _, s in a] != [s for _, s in c]  # another link draws its own stream


def test_latency_delays_every_frame_and_keeps_the_order():
    got, _ = run_uplink(Impairment(latency_s=0.05), 200, spacing_s=0.0005)
    assert [s for _, s in got] == list(range(200))
    delays = [d for d, _ in got]
    assert min(delays) >= 0.049 and sorted(delays)[len(delays) // 2] < 0.2


def test_jitter_spreads_the_delay_and_may_reorder():
    got, _ = run_uplink(Impairment(latency_s=0.03, jitter_s=0.03), 300, spacing_s=0.0005)
    seqs = [s for _, s in got]
    assert sorted(seqs) == list(range(300))  # nothing lost
    assert seqs != list(range(300))  # 60 ms spread over 150 ms of sending: some overtake
    delays = [d for d, _ in got]
    assert min(delays) >= 0.0 and max(delays) < 0.06 + 0.5  # + a stalled event loop
    assert min(delays) < 0.015 and max(delays) > 0.045  # spread over [0, 60] ms


def test_a_setpoint_is_a_decision_frame_until_one_gets_through():
    """Downlink: the tries of a new target until delivered are decision frames; re-streams
    of a target the vehicle has are background; each try is counted."""
    tally = RadioTally()
    radio = LinkRadio(Impairment(loss=0.4), 3, 0, [tally])
    written: list[bytes] = []
    tries = []
    for k in range(400):  # 400 rounds, each a new target streamed 6 times
        before = tally.frames(DOWN, True)[0]
        for _ in range(6):
            radio.downlink([setpoint(473977420 + k)], written.append)
        tries.append(tally.frames(DOWN, True)[0] - before)
    sent, delivered, lost = tally.frames(DOWN, True)
    reached = {MAV.decode(bytearray(f)).lat_int for f in written}  # targets that got through
    assert sent == sum(tries) and delivered == len(reached) and lost == sent - delivered
    assert all(1 <= t <= 6 for t in tries)
    # geometric number of tries: mean 1 / 0.6 = 1.67 (truncated at 6); 400 rounds: +- 0.15
    assert 1.45 <= sum(tries) / len(tries) <= 1.9
    bg_sent, bg_delivered, bg_lost = tally.frames(DOWN, False)
    assert sent + bg_sent == 2400 and lost + bg_lost == 2400 - len(written)


def test_mission_keys_pick_the_wire_and_refuse_hostile_values():
    base = {"agents": {"count": 5}}
    m = parse_mission({**base, "scheme": {"kind": "dt", "channel": {
        "loss": 0.2, "latency_ms": 50, "jitter_ms": 10}}})
    assert link_impairment(m) == (Impairment(0.2, 0.05, 0.01), "scheme.channel")
    assert core_scheme(m).channel.loss == 0.0  # the wire loses dt's frames, not the core
    m = parse_mission({**base, "scheme": {"kind": "bs", "channel": {"loss": 0.3}}})
    assert link_impairment(m)[0] == Impairment()  # bs: the companion link is clean ...
    assert radio_plan(m, []) is None  # (no radio at all: the wire is untouched)
    assert core_scheme(m).channel.loss == 0.3  # ... and the core models the UAV exchange
    m = parse_mission({**base, "scheme": {"kind": "d2d"},
                       "vehicles": {"link": {"loss": 0.1, "latency_ms": 20}}})
    assert link_impairment(m) == (Impairment(0.1, 0.02, 0.0), "vehicles.link")
    assert m.vehicles.emulate is not None  # `link` alone keeps the embedded emulator
    bad = [
        ({"scheme": {"channel": {"latency_ms": float("nan")}}}, "scheme.channel.latency_ms"),
        ({"scheme": {"channel": {"latency_ms": float("inf")}}}, "scheme.channel.latency_ms"),
        ({"scheme": {"channel": {"latency_ms": 1e9}}}, "scheme.channel.latency_ms"),
        ({"scheme": {"channel": {"latency_ms": 10, "jitter_ms": 20}}},
         "scheme.channel.jitter_ms"),
        ({"scheme": {"kind": "bs"}, "vehicles": {"link": {"latency_ms": -1}}},
         "vehicles.link.latency_ms"),
        ({"scheme": {"kind": "bs"}, "vehicles": {"link": {"loss": 1.5}}}, "vehicles.link.loss"),
        ({"scheme": {"kind": "dt"}, "vehicles": {"link": {"loss": 0.1}}}, "vehicles.link"),
        ({"scheme": {"kind": "bs", "channel": {"latency_ms": 50}}}, "scheme.channel.latency_ms"),
    ]
    for extra, key in bad:
        with pytest.raises(MissionError, match=key.replace(".", r"\.")):
            parse_mission({**base, **extra})


def test_a_round_trip_longer_than_the_round_timeout_is_refused_before_anything_flies(tmp_path):
    m = parse_mission({"agents": {"count": 2}, "flight": {"round_timeout_s": 1.0},
                       "scheme": {"channel": {"latency_ms": 400, "jitter_ms": 100}}})
    with pytest.raises(MissionError, match=r"scheme\.channel\.latency_ms: a round trip"):
        run_mission(m, tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()


def test_transport_applies_the_radio_to_real_udp_both_ways():
    """Two loopback sockets: 2000 datagrams each way through a server transport whose radio
    loses 30 %; what arrives on either side is what the radio says it delivered."""
    plan = RadioPlan(Impairment(loss=0.3, latency_s=0.01), seed=9)
    radio = plan.link([0])
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.setblocking(False)
    got_server: list[int] = []

    def on_data(data: bytes, _addr) -> int:
        got_server.append(seq_of(data))
        return 1

    async def main() -> list[int]:
        t = Transport(parse_url(f"udpout:127.0.0.1:{peer.getsockname()[1]}"), on_data,
                      radio=radio)
        await t.open()
        got_peer: list[int] = []
        try:
            for i in range(2000):
                t.send(frame(i))
                peer.sendto(frame(i), t.local_addr)
                if i % 50 == 0:
                    await asyncio.sleep(0.002)
                    got_peer += _drain(peer)
            deadline = time.monotonic() + 3.0
            while time.monotonic() < deadline and len(got_server) < plan.total.frames(UP, False)[1]:
                await asyncio.sleep(0.01)
            await asyncio.sleep(0.05)
            got_peer += _drain(peer)
        finally:
            t.close()
        return got_peer

    try:
        got_peer = asyncio.run(main())
    finally:
        peer.close()
    up, down = plan.total.frames(UP, False), plan.total.frames(DOWN, False)
    assert up[0] == down[0] == 2000
    assert len(got_server) == up[1] and len(got_peer) == down[1]
    for n_lost in (up[2], down[2]):  # 600 +- 4 sd (sd = 20.5)
        assert 520 <= n_lost <= 680
    assert got_server == sorted(got_server) and got_peer == sorted(got_peer)  # order kept


def _drain(sock: socket.socket) -> list[int]:
    out = []
    while True:
        try:
            data = sock.recv(65535)
        except BlockingIOError:
            return out
        out.append(seq_of(data))


def test_a_shared_port_gives_every_vehicle_address_its_own_radio():
    """Three vehicles behind one udpin port, each from its own address: one radio each (lost
    frames counted per vehicle), what arrives is what its radio delivered."""
    from mavswarm.twin.fleet_io import FleetIO
    from mavswarm.twin.link import RX, Link, Traffic

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    url = f"udpin:127.0.0.1:{port}"
    plan = RadioPlan(Impairment(loss=0.5), seed=4)
    io = FleetIO([(url, None)] * 3, lambda i, m: None, round_traffic=Traffic(), radio=plan)
    senders = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(3)]
    hbs = [Link(src_system=k + 1, src_component=1).pack(
        mavlink2.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3)) for k in range(3)]

    async def main() -> None:
        await io.open()
        try:
            for _ in range(300):
                for k, sock in enumerate(senders):
                    sock.sendto(hbs[k], ("127.0.0.1", port))
                await asyncio.sleep(0.001)
            for _ in range(100):
                if plan.total.frames(UP, False)[0] >= 900:
                    break
                await asyncio.sleep(0.02)
        finally:
            io.close()

    try:
        asyncio.run(main())
    finally:
        for sock in senders:
            sock.close()
    assert len(plan.radios) == 3  # one per sender address
    for radio in plan.radios:
        sent, delivered, lost = radio.tally.frames(UP, False)
        assert sent == 300 and 110 <= lost <= 190  # 150 +- 4.6 sd
    for k, ch in enumerate(io.channels):
        got = ch.traffic.msgs[(RX, "HEARTBEAT")][0]
        assert got in {r.tally.frames(UP, False)[1] for r in plan.radios}, (k, got)
    assert sum(ch.traffic.msgs[(RX, "HEARTBEAT")][0] for ch in io.channels) == \
        plan.total.frames(UP, False)[1]


def test_a_tcp_stream_is_framed_before_the_radio():
    """A TCP link whose bytes arrive in 7-byte pieces: the radio still sees whole frames (each
    kept or lost whole), and what the codec gets decodes frame for frame."""
    plan = RadioPlan(Impairment(loss=0.3, latency_s=0.005), seed=2)
    frames = [frame(i) for i in range(400)]
    got: list[int] = []

    def on_data(data: bytes, _addr) -> int:
        got.append(seq_of(data))  # one whole frame per call
        return 1

    async def main() -> None:
        async def serve(_reader, writer):
            blob = b"".join(frames)
            for i in range(0, len(blob), 7):
                writer.write(blob[i:i + 7])
                await writer.drain()
            await asyncio.sleep(0.3)
            writer.close()

        server = await asyncio.start_server(serve, "127.0.0.1", 0)
        port = server.sockets[0].getsockname()[1]
        t = Transport(parse_url(f"tcp:127.0.0.1:{port}"), on_data, radio=plan.link([0]))
        await t.open()
        try:
            for _ in range(200):
                if plan.total.frames(UP, False)[0] >= 400:
                    break
                await asyncio.sleep(0.01)
            await asyncio.sleep(0.05)
        finally:
            t.close()
            server.close()

    asyncio.run(main())
    sent, delivered, lost = plan.total.frames(UP, False)
    assert sent == 400 and len(got) == delivered and 80 <= lost <= 160  # 120 +- 4.4 sd
    assert got == sorted(got)
