"""Fly one vehicle with pymavlink: connect, arm, take off, offboard to a point, land.

Start an emulated vehicle first (it sends to UDP 14540, as PX4 SITL instance 0 does):

    mavswarm emulate --count 1
    python docs/examples/pymavlink_fly.py                 # udpin:0.0.0.0:14540

Plain MAVLink, the way PX4 wants it: ARM, NAV_TAKEOFF (altitude AMSL), a setpoint stream
(SET_POSITION_TARGET_LOCAL_NED, position only) before DO_SET_MODE OFFBOARD, NAV_LAND, DISARM.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

from pymavlink import mavutil

MAV = mavutil.mavlink
POSITION_ONLY = 3576  # type_mask: ignore velocity, acceleration, yaw and yaw rate
PX4_MAIN_MODE_OFFBOARD = 6


class Flight:
    """One vehicle over one pymavlink connection."""

    def __init__(self, url: str, timeout_s: float) -> None:
        self.link = mavutil.mavlink_connection(url, source_system=255, source_component=190)
        self.timeout_s = timeout_s
        hb = self.link.wait_heartbeat(timeout=timeout_s)
        if hb is None:
            raise TimeoutError(f"no heartbeat on {url}")
        self.sys, self.comp = self.link.target_system, self.link.target_component
        self._last_hb = 0.0

    def keep_alive(self) -> None:
        """A GCS heartbeat once a second (PX4 watches the link)."""
        if time.monotonic() - self._last_hb >= 1.0:
            self._last_hb = time.monotonic()
            self.link.mav.heartbeat_send(MAV.MAV_TYPE_GCS, MAV.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def command(self, cmd: int, *params: float) -> None:
        """COMMAND_LONG, resent until its COMMAND_ACK says ACCEPTED."""
        p = list(params) + [0.0] * (7 - len(params))
        for attempt in range(5):
            self.link.mav.command_long_send(self.sys, self.comp, cmd, attempt, *p)
            ack = self.wait("COMMAND_ACK", lambda m, c=cmd: m.command == c, 1.0)
            if ack is not None:
                if ack.result != MAV.MAV_RESULT_ACCEPTED:
                    raise RuntimeError(f"command {cmd} refused: result {ack.result}")
                return
        raise TimeoutError(f"no COMMAND_ACK for command {cmd}")

    def wait(self, mtype: str, ok=lambda m: True, timeout_s: float | None = None,
             every=None):
        """The next `mtype` message for which `ok(msg)` holds, or None after the timeout;
        `every()` runs between messages (to stream setpoints)."""
        end = time.monotonic() + (self.timeout_s if timeout_s is None else timeout_s)
        while time.monotonic() < end:
            self.keep_alive()
            if every is not None:
                every()
            m = self.link.recv_match(type=mtype, blocking=True, timeout=0.1)
            if m is not None and m.get_srcSystem() == self.sys and ok(m):
                return m
        return None

    def must(self, mtype: str, ok, what: str, every=None, timeout_s: float | None = None):
        """`wait` that raises TimeoutError naming `what`."""
        m = self.wait(mtype, ok, timeout_s, every)
        if m is None:
            raise TimeoutError(f"timed out waiting for {what}")
        return m


def fly(url: str, alt_m: float, north_m: float, east_m: float, timeout_s: float) -> None:
    """The whole flight; prints one line per step."""
    f = Flight(url, timeout_s)
    print(f"connected to system {f.sys}", flush=True)
    pos = f.must("GLOBAL_POSITION_INT", lambda m: True, "a position")
    home_amsl_m = (pos.alt - pos.relative_alt) / 1000.0
    f.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    print("armed", flush=True)
    nan = math.nan
    f.command(MAV.MAV_CMD_NAV_TAKEOFF, nan, nan, nan, nan, nan, nan, home_amsl_m + alt_m)
    f.must("GLOBAL_POSITION_INT", lambda m: abs(m.relative_alt / 1000.0 - alt_m) < 0.5,
           "take-off altitude")
    print(f"took off to {alt_m:g} m", flush=True)

    def setpoint() -> None:  # local NED from home, streamed at ~10 Hz
        now = time.monotonic()
        if now - getattr(setpoint, "t", 0.0) >= 0.1:
            setpoint.t = now
            f.link.mav.set_position_target_local_ned_send(
                0, f.sys, f.comp, MAV.MAV_FRAME_LOCAL_NED, POSITION_ONLY,
                north_m, east_m, -alt_m, 0, 0, 0, 0, 0, 0, 0, 0)

    f.wait("HEARTBEAT", lambda m: False, 1.0, every=setpoint)  # stream before OFFBOARD
    f.command(MAV.MAV_CMD_DO_SET_MODE,
              MAV.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV.MAV_MODE_FLAG_SAFETY_ARMED,
              PX4_MAIN_MODE_OFFBOARD)
    f.must("LOCAL_POSITION_NED",
           lambda m: math.dist((m.x, m.y, m.z), (north_m, east_m, -alt_m)) < 1.0,
           "offboard target", every=setpoint)
    print(f"offboard: reached north {north_m:g} m, east {east_m:g} m", flush=True)
    f.command(MAV.MAV_CMD_NAV_LAND)
    f.must("EXTENDED_SYS_STATE", lambda m: m.landed_state == MAV.MAV_LANDED_STATE_ON_GROUND,
           "touchdown", timeout_s=timeout_s * 3)
    f.command(MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    print("landed and disarmed", flush=True)


def main() -> int:
    """Parse the options and fly."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--url", default="udpin:0.0.0.0:14540",
                   help="pymavlink connection URL (default udpin:0.0.0.0:14540)")
    p.add_argument("--alt", type=float, default=5.0, help="take-off altitude, m (default 5)")
    p.add_argument("--north", type=float, default=10.0, help="target north of home, m (default 10)")
    p.add_argument("--east", type=float, default=-5.0, help="target east of home, m (default -5)")
    p.add_argument("--timeout", type=float, default=30.0,
                   help="seconds to wait for each step (default 30)")
    a = p.parse_args()
    try:
        fly(a.url, a.alt, a.north, a.east, a.timeout)
    except (TimeoutError, RuntimeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
