"""The real MAVSDK client (mavsdk 4.x native binding) flies emulated vehicles: 1, then 3 at once.

Layout: one `Mavsdk` per vehicle. The single-vehicle test uses PX4's layout (the vehicle sends to
a fixed port where MAVSDK listens, udpin://); the three-vehicle test uses the udpin vehicle
mode (MAVSDK sends first, udpout://, and the vehicle answers whoever talks to it). All ports are
chosen free on 127.0.0.1; the fleet runs at speed factor 4 to keep the test short while the
command and offboard timeouts stay in wall-clock terms.
"""

from __future__ import annotations

import asyncio
import math
import time

import pytest

mavsdk = pytest.importorskip("mavsdk")

from mavsdk.asyncio import Autopilot, ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import (  # noqa: E402
    OffboardAsync,
    PositionGlobalYaw,
    PositionNedYaw,
)
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402

from mavswarm.geodesy import latlon_to_ne, ne_to_latlon  # noqa: E402
from sim_backend.client import free_udp_port  # noqa: E402
from sim_backend.fleet import Fleet, FleetConfig  # noqa: E402

pytestmark = pytest.mark.timeout(240)
SPEED = 4.0
ALT = 5.0


async def until(pred, timeout_s: float = 20.0, what: str = "condition") -> None:
    """Await `pred()` (async or not) becoming truthy, polling every 50 ms."""
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while True:
        r = pred()
        if asyncio.iscoroutine(r):
            r = await r
        if r:
            return
        if loop.time() > end:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(0.05)


def near(fleet: Fleet, i: int, ne: tuple[float, float], up: float, tol: float = 1.0):
    def check() -> bool:
        s = fleet.state(i)
        n, e = s["pos_ne_m"]
        return math.dist((n, e, s["up_m"]), (*ne, up)) < tol
    return check


async def fly(fleet: Fleet, i: int, url: str) -> None:
    """The whole MAVSDK sequence against vehicle i."""
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as m:
        await m.add_any_connection(url)
        s = await m.first_autopilot(timeout_s=20)
        assert s is not None, "no autopilot discovered"
        await until(s.is_connected, what="is_connected")
        await until(lambda: _is_px4(s), what="autopilot PX4")
        tel, act, off = TelemetryAsync(s), ActionAsync(s), OffboardAsync(s)
        await until(tel.health_all_ok, what="health_all_ok")
        assert (await tel.health()).is_armable
        await act.arm()
        await act.set_takeoff_altitude(ALT)
        assert abs(await act.get_takeoff_altitude() - ALT) < 1e-3
        await act.takeoff()
        home = fleet.state(i)["home_ne_m"]
        await until(near(fleet, i, home, ALT, 0.3), what="take-off altitude")
        await until(tel.in_air, what="in_air")

        target = (home[0] + 8.0, home[1] - 6.0)  # the local frame origin is the vehicle's home
        await off.set_position_ned(PositionNedYaw(8.0, -6.0, -ALT, 0.0))
        await off.start()
        await until(near(fleet, i, target, ALT), what="offboard NED target")
        await until(lambda: _client_ned_near(tel, (8.0, -6.0, -ALT)), what="MAVSDK sees NED")
        pos = await tel.position()
        assert pos.relative_altitude_m == pytest.approx(ALT, abs=1.0)

        g_ne = (home[0] - 4.0, home[1] + 7.0)
        lat, lon = ne_to_latlon(*g_ne, fleet.cfg.origin)
        await off.set_position_global(PositionGlobalYaw(
            float(lat), float(lon), ALT + 2.0, 0.0, PositionGlobalYaw.AltitudeType.REL_HOME))
        await until(near(fleet, i, g_ne, ALT + 2.0), what="offboard global target")
        await until(lambda: _client_global_near(tel, float(lat), float(lon), ALT + 2.0),
                    what="MAVSDK sees the global target")
        await off.stop()
        await until(lambda: fleet.state(i)["mode"] == "AUTO.LOITER", what="HOLD after stop")
        await act.land()
        await until(lambda: not fleet.state(i)["height_m"] > 0.05, 60, what="touchdown")
        await until(lambda: _not(tel.in_air()), what="not in_air")
        await act.disarm()
        await until(lambda: not fleet.state(i)["armed"], what="disarmed")


async def _client_ned_near(tel, ned: tuple[float, float, float]) -> bool:
    p = (await tel.position_velocity_ned()).position
    return math.dist((p.north_m, p.east_m, p.down_m), ned) < 1.0


async def _client_global_near(tel, lat: float, lon: float, rel_alt: float) -> bool:
    p = await tel.position()
    n, e = latlon_to_ne(p.latitude_deg, p.longitude_deg, (lat, lon, 0.0))
    return math.dist((float(n), float(e), p.relative_altitude_m), (0.0, 0.0, rel_alt)) < 1.0


async def _not(coro) -> bool:
    return not await coro


async def _is_px4(s) -> bool:
    return await s.autopilot_type() == Autopilot.PX4


def test_mavsdk_one_vehicle_px4_layout() -> None:
    port = free_udp_port()
    cfg = FleetConfig(count=1, listen_ports=[0], send_ports=[port], speed_factor=SPEED)
    with Fleet(cfg) as fleet:
        asyncio.run(fly(fleet, 0, f"udpin://127.0.0.1:{port}"))
        c = fleet.counters(0)
        assert c.get("rx_SET_POSITION_TARGET_LOCAL_NED", 0) > 10
        assert c.get("rx_SET_POSITION_TARGET_GLOBAL_INT", 0) > 10


def test_mavsdk_three_vehicles_at_once() -> None:
    n = 3
    cfg = FleetConfig(count=n, listen_ports=[0] * n, send_ports=[None] * n, speed_factor=SPEED,
                      homes_ne_m=[[0.0, 0.0], [0.0, 10.0], [10.0, 0.0]])
    with Fleet(cfg) as fleet:
        async def main() -> None:
            await asyncio.gather(*(
                fly(fleet, i, "udpout://{}:{}".format(*fleet.endpoint(i))) for i in range(n)))
        asyncio.run(main())
        for i in range(n):
            assert fleet.state(i)["armed"] is False
            assert fleet.counters(i).get("rx_COMMAND_LONG", 0) >= 6


def test_mavsdk_one_vehicle_lockstep() -> None:
    """As fast as the CPU allows: timeouts stay in wall-clock terms, heartbeats keep coming.
    The flight's simulated time (take-off, two moves, landing: about 29 s) runs ahead of the
    wall clock (about 25x on a quiet machine; 2x is asked)."""
    cfg = FleetConfig(count=1, listen_ports=[0], send_ports=[None], lockstep=True,
                      physics_hz=25.0)
    t0 = time.monotonic()
    with Fleet(cfg) as fleet:
        asyncio.run(fly(fleet, 0, "udpout://{}:{}".format(*fleet.endpoint(0))))
        wall = time.monotonic() - t0
        assert fleet.sim_time_s > 20.0  # the whole flight was simulated
        assert fleet.sim_time_s > 2.0 * wall, (fleet.sim_time_s, wall)
