"""Fly one vehicle with MAVSDK-Python 4: connect, arm, take off, offboard to a point, land.

Start an emulated vehicle first (it sends to UDP 14540, as PX4 SITL instance 0 does):

    mavswarm emulate --count 1
    python docs/examples/mavsdk_fly.py                    # udpin://0.0.0.0:14540

The same script flies PX4 SITL unchanged. Options: the connection URL, the take-off
altitude (m) and the offboard target north/east of home (m).
"""

from __future__ import annotations

import argparse
import asyncio
import math
import sys

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync


async def until(pred, timeout_s: float, what: str) -> None:
    """Poll `pred()` (a coroutine function) every 0.1 s until it is true, or fail."""
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout_s
    while not await pred():
        if loop.time() > end:
            raise TimeoutError(f"timed out waiting for {what}")
        await asyncio.sleep(0.1)


async def fly(url: str, alt_m: float, north_m: float, east_m: float, timeout_s: float) -> None:
    """The whole flight; prints one line per step."""
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as mav:
        await mav.add_any_connection(url)
        vehicle = await mav.first_autopilot(timeout_s=timeout_s)
        if vehicle is None:
            raise TimeoutError(f"no autopilot on {url}")
        tel, act, off = TelemetryAsync(vehicle), ActionAsync(vehicle), OffboardAsync(vehicle)
        print("connected", flush=True)
        await until(tel.health_all_ok, timeout_s, "health (GPS, home)")
        await act.arm()
        print("armed", flush=True)
        await act.set_takeoff_altitude(alt_m)
        await act.takeoff()

        async def at_altitude() -> bool:
            return abs((await tel.position()).relative_altitude_m - alt_m) < 0.5

        await until(at_altitude, timeout_s, "take-off altitude")
        print(f"took off to {alt_m:g} m", flush=True)
        # offboard needs a setpoint before start; NED is relative to home
        await off.set_position_ned(PositionNedYaw(north_m, east_m, -alt_m, 0.0))
        await off.start()

        async def at_target() -> bool:
            p = (await tel.position_velocity_ned()).position
            return math.dist((p.north_m, p.east_m, p.down_m), (north_m, east_m, -alt_m)) < 1.0

        await until(at_target, timeout_s, "offboard target")
        print(f"offboard: reached north {north_m:g} m, east {east_m:g} m", flush=True)
        await off.stop()
        await act.land()

        async def on_ground() -> bool:
            return not await tel.in_air()

        await until(on_ground, timeout_s * 3, "touchdown")
        await act.disarm()
        print("landed and disarmed", flush=True)


def main() -> int:
    """Parse the options and fly."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--url", default="udpin://0.0.0.0:14540",
                   help="MAVSDK connection URL (default udpin://0.0.0.0:14540)")
    p.add_argument("--alt", type=float, default=5.0, help="take-off altitude, m (default 5)")
    p.add_argument("--north", type=float, default=10.0, help="target north of home, m (default 10)")
    p.add_argument("--east", type=float, default=-5.0, help="target east of home, m (default -5)")
    p.add_argument("--timeout", type=float, default=30.0,
                   help="seconds to wait for each step (default 30)")
    a = p.parse_args()
    try:
        asyncio.run(fly(a.url, a.alt, a.north, a.east, a.timeout))
    except (TimeoutError, RuntimeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
