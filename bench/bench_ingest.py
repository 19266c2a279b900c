"""Ingest path of the twin server: datagrams/s it absorbs from a PX4-like telemetry firehose,
against a bare pymavlink parse of the same datagrams in the same run.

    python bench/bench_ingest.py                 # in-process codec figure + real UDP, ~40 s
    python bench/bench_ingest.py --udp-rate 20000 --seconds 5

The mix is PX4 v1.16's API link before the twin's stream plan takes effect (per vehicle and
second of sim time: ATTITUDE 98, HIGHRES_IMU 50, ATTITUDE_QUATERNION 50, GLOBAL_POSITION_INT
49, LOCAL_POSITION_NED 30, ODOMETRY 30, ...; ids the dialect lacks, e.g. 380, included), one
frame per datagram. 5 PX4 SIH instances at 10x send about 5 x 3,200 = 16,000 datagrams/s.

1. codec: the server's per-datagram work (framing, header-only counting and CRC of what it
   does not read, decoding and the twin session for what it reads, the tlog hook) vs
   `MAVLink.parse_buffer` per datagram (pymavlink's usual path, decoding everything).
2. udp: a sender process blasts the mix at `--udp-rate` datagrams/s over loopback to 5 ports;
   the real `FleetIO` with 5 twin sessions receives it, then a bare pymavlink reader on
   asyncio does the same; each reports the datagrams/s it processed and the share it lost.
"""

from __future__ import annotations

import argparse
import asyncio
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from mavswarm.twin.fleet_io import FleetIO  # noqa: E402
from mavswarm.twin.link import Link, Traffic  # noqa: E402
from mavswarm.twin.vehicle_session import (  # noqa: E402
    TWIN_DECODES,
    SessionConfig,
    VehicleSession,
)

# Hz per vehicle at 1x, PX4 v1.16 SIH API link with the default "onboard" streams
MIX_HZ = {"ATTITUDE": 98, "HIGHRES_IMU": 50, "ATTITUDE_QUATERNION": 50,
          "GLOBAL_POSITION_INT": 49, "LOCAL_POSITION_NED": 30, "ODOMETRY": 30,
          "SERVO_OUTPUT_RAW": 10, "ALTITUDE": 10, "TIMESYNC": 10, "SYS_STATUS": 5,
          "EXTENDED_SYS_STATE": 5, "VFR_HUD": 4, "HEARTBEAT": 1, "UNKNOWN_380": 2}


def _msg(name: str, k: int):
    m = mavlink2
    return {
        "ATTITUDE": lambda: m.MAVLink_attitude_message(k, 0.01, 0.02, 1.5, 0.0, 0.0, 0.0),
        "HIGHRES_IMU": lambda: m.MAVLink_highres_imu_message(k, 0.1, 0.0, -9.8, 0, 0, 0, 0.2,
                                                              0.0, 0.4, 1013.0, 0, 0, 20.0, 7),
        "ATTITUDE_QUATERNION": lambda: m.MAVLink_attitude_quaternion_message(
            k, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        "GLOBAL_POSITION_INT": lambda: m.MAVLink_global_position_int_message(
            k, 473977420, 85455940, 498000, 10000, 1, 2, 0, 9000),
        "LOCAL_POSITION_NED": lambda: m.MAVLink_local_position_ned_message(
            k, 1.0, 2.0, -10.0, 0.0, 0.0, 0.0),
        "ODOMETRY": lambda: m.MAVLink_odometry_message(
            k * 1000, 1, 8, 1.0, 2.0, -10.0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, [0] * 21, [0] * 21),
        "SERVO_OUTPUT_RAW": lambda: m.MAVLink_servo_output_raw_message(
            k, 0, 1500, 1500, 1500, 1500, 0, 0, 0, 0),
        "ALTITUDE": lambda: m.MAVLink_altitude_message(k, 498.0, 498.0, 10.0, 10.0, 10.0, 5.0),
        "TIMESYNC": lambda: m.MAVLink_timesync_message(0, k * 1000),
        "SYS_STATUS": lambda: m.MAVLink_sys_status_message(0x1000003F, 0x1000003F, 0x1000003F,
                                                            100, 12000, 500, 80, 0, 0, 0, 0, 0,
                                                            0),
        "EXTENDED_SYS_STATE": lambda: m.MAVLink_extended_sys_state_message(0, 2),
        "VFR_HUD": lambda: m.MAVLink_vfr_hud_message(0.0, 0.0, 90, 50, 498.0, 0.0),
        "HEARTBEAT": lambda: m.MAVLink_heartbeat_message(2, 12, 129, 0x60000, 4, 3),
    }[name]()


def _unknown(sysid: int, seq: int) -> bytes:
    from fastcrc.crc16 import mcrf4xx
    body = bytes([0xFD, 4, 0, 0, seq & 0xFF, sysid, 1]) + (380).to_bytes(3, "little") + b"1234"
    return body + mcrf4xx(body[1:], 0xFFFF).to_bytes(2, "little")


def firehose(sysid: int, seconds: float = 1.0) -> list[bytes]:
    """One vehicle's datagrams for `seconds` of sim time, interleaved as PX4 sends them."""
    link = Link(src_system=sysid, src_component=1)
    events = []
    for name, hz in MIX_HZ.items():
        n = int(hz * seconds)
        events += [(k / hz, name, k) for k in range(n)]
    out = []
    for t, name, k in sorted(events):
        if name == "UNKNOWN_380":
            out.append(_unknown(sysid, k))
        else:
            out.append(link.pack(_msg(name, int(t * 1000))))
    return out


def server_ingest(grams: list[bytes], sysid: int) -> float:
    """Datagrams/s through the server's per-datagram path: Link (fast path) + session."""
    rounds = Traffic()
    log = bytearray()
    link = Link(expected_sysid=sysid, expected_compid=1, decode=TWIN_DECODES, shared=rounds,
                on_frame=lambda _d, f: log.extend(f))
    session = VehicleSession(0, sysid, SessionConfig())
    return _rate(grams, lambda g: [session.handle(m, 0.0) for m in link.receive(g)])


def bare_parse(grams: list[bytes]) -> float:
    """Datagrams/s through pymavlink's MAVLink.parse_buffer (decodes every frame)."""
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    return _rate(grams, mav.parse_buffer)


def _rate(grams: list[bytes], fn, min_s: float = 1.0) -> float:
    for g in grams[:200]:
        fn(g)
    n = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < min_s:
        for g in grams:
            fn(g)
        n += len(grams)
    return n / (time.perf_counter() - t0)


SENDER = r'''
import socket, sys, time, pickle
ports, rate, seconds = pickle.loads(sys.stdin.buffer.read())
grams = pickle.load(open(sys.argv[1], "rb"))
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
n = 0
t0 = time.perf_counter()
k = 0
while True:
    el = time.perf_counter() - t0
    if el >= seconds:
        break
    due = int(el * rate)
    while n < due:
        g = grams[k % len(grams)]
        s.sendto(g[1], ("127.0.0.1", ports[g[0]]))
        n += 1
        k += 1
    time.sleep(0.002)
print(n)
'''


async def _udp_server(ports: list[int], socks, bare: bool, seconds: float) -> int:
    """Processed datagrams over `seconds`: the real FleetIO + sessions, or a bare reader."""
    count = [0]
    if bare:
        loop = asyncio.get_running_loop()
        transports = []

        class Bare(asyncio.DatagramProtocol):
            def __init__(self) -> None:
                self.mav = mavlink2.MAVLink(None)
                self.mav.robust_parsing = True

            def datagram_received(self, data, addr) -> None:
                self.mav.parse_buffer(data)
                count[0] += 1

        for s in socks:
            t, _ = await loop.create_datagram_endpoint(Bare, sock=s)
            transports.append(t)
        await asyncio.sleep(seconds)
        for t in transports:
            t.close()
        return count[0]
    sessions = [VehicleSession(i, i + 1, SessionConfig()) for i in range(len(ports))]
    urls = [(f"udpin:127.0.0.1:{p}", i + 1) for i, p in enumerate(ports)]
    io = FleetIO(urls, lambda i, m: sessions[i].handle(m, 0.0), round_traffic=Traffic(),
                 sockets=socks, decode=TWIN_DECODES)
    await io.open()
    await asyncio.sleep(seconds)
    io.close()
    for ch in io.channels:
        count[0] += ch.traffic.total("rx")[0]
    return count[0]


def udp_run(rate: float, seconds: float, bare: bool, n_vehicles: int = 5) -> tuple[int, int]:
    """(datagrams sent, datagrams processed) for one blast."""
    import pickle
    import tempfile

    socks = []
    for _ in range(n_vehicles):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.setblocking(False)
        socks.append(s)
    ports = [s.getsockname()[1] for s in socks]
    per = [firehose(i + 1, 2.0) for i in range(n_vehicles)]
    mixed = [(i, g) for k in range(len(per[0])) for i in range(n_vehicles) if k < len(per[i])
             for g in (per[i][k],)]
    with tempfile.NamedTemporaryFile(suffix=".pkl", delete=False) as fh:
        pickle.dump(mixed, fh)
    proc = subprocess.Popen([sys.executable, "-c", SENDER, fh.name], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE)
    try:
        proc.stdin.write(pickle.dumps((ports, rate, seconds)))
        proc.stdin.close()
        got = asyncio.run(_udp_server(ports, socks, bare, seconds + 0.5))
        sent = int(proc.stdout.read().decode().strip() or 0)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        Path(fh.name).unlink(missing_ok=True)
        for s in socks:
            s.close()
    return sent, got


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--udp-rate", type=float, default=16000.0, help="datagrams/s sent (all 5)")
    p.add_argument("--seconds", type=float, default=4.0)
    p.add_argument("--no-udp", action="store_true")
    args = p.parse_args(argv)
    grams = firehose(1, 2.0)
    server = server_ingest(grams, 1)
    bare = bare_parse(grams)
    print(f"codec: server {server:,.0f} datagrams/s, bare pymavlink parse {bare:,.0f} "
          f"datagrams/s, ratio {server / bare:.2f}")
    if args.no_udp:
        return 0
    for label, is_bare in (("server (FleetIO + 5 sessions)", False),
                           ("bare pymavlink reader", True)):
        sent, got = udp_run(args.udp_rate, args.seconds, is_bare)
        print(f"udp {label}: sent {sent / args.seconds:,.0f}/s, processed "
              f"{got / args.seconds:,.0f}/s, lost {max(0, sent - got) / max(sent, 1):.1%}",
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
