"""`mavswarm emulate` / `python -m sim_backend`: run a fleet until SIGINT/SIGTERM.

    python -m sim_backend --count 3 --speed-factor 2 --control-port 14600

Vehicle i listens on 127.0.0.1:(P + 40 + i) and sends to (P + i) (PX4's offboard-API layout,
P = --base-port, default 14540); `--listen-base-port L` moves the listen ports to L + i (needed
above 40 vehicles), `--udpin` makes every vehicle answer whoever talks to it instead of sending
to P + i, and `--gcs-port G` makes every vehicle send to G (PX4's GCS link: G = 14550 is where
QGroundControl listens). Faults through the control socket, see `sim_backend.control`.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time

from sim_backend.config import FleetConfig
from sim_backend.control import ControlServer
from sim_backend.fleet import Fleet

EPILOG = """control socket (--control-port C, UDP on 127.0.0.1, one command per datagram):
  kill I | revive I | cut I SECONDS | drop I P | sensor I fail|ok | state I | counters I | ping
  e.g.  python -c "import socket; socket.socket(2, 2).sendto(b'kill 0', ('127.0.0.1', C))"
"""


def _floats(n: int, what: str):
    def parse(text: str) -> tuple[float, ...]:
        try:
            values = tuple(float(x) for x in text.split(","))
        except ValueError:
            values = ()
        if len(values) != n or not all(abs(v) < float("inf") for v in values):
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
        return values
    return parse


def _positive(kind: type):
    def parse(text: str):
        try:
            v = kind(text)
        except ValueError:
            v = None
        if v is None or not v > 0 or v != v or v == float("inf"):
            raise argparse.ArgumentTypeError(f"expected a positive {kind.__name__}, got {text!r}")
        return v
    return parse


def _port(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = -1
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"expected a port 0..65535, got {text!r}")
    return v


def _key(text: str) -> bytes:
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != 32:
        raise argparse.ArgumentTypeError(f"expected 64 hex digits (32 bytes), got {text!r}")
    return key


def _stream_rate(text: str) -> tuple[str, float]:
    name, _, hz = text.partition("=")
    try:
        rate = float(hz)
    except ValueError:
        rate = -1.0
    if not name or not 0.0 <= rate < float("inf"):
        raise argparse.ArgumentTypeError(f"expected NAME=HZ (HZ >= 0), got {text!r}")
    return name.upper(), rate


def add_emulate_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the `emulate` options to `parser`."""
    g = parser.add_argument
    g("--count", type=_positive(int), default=1, help="number of vehicles (default 1)")
    g("--origin", type=_floats(3, "lat,lon,alt"), default=(47.397742, 8.545594, 488.0),
      help="mission frame origin lat,lon,alt (deg, deg, m AMSL) (default 47.397742,8.545594,488)")
    g("--speed-factor", type=_positive(float), default=1.0,
      help="simulated seconds per wall second, like PX4_SIM_SPEED_FACTOR (default 1)")
    g("--lockstep", action="store_true",
      help="run as fast as the CPU allows (default: off, paced by --speed-factor)")
    g("--base-port", type=_port, default=14540, help="vehicle i sends to P + i (default 14540)")
    g("--listen-base-port", type=_port, default=None,
      help="vehicle i listens on L + i (default base port + 40)")
    dest = parser.add_mutually_exclusive_group().add_argument
    dest("--udpin", action="store_true",
         help="answer whoever talks to a vehicle (no fixed dest; default: off)")
    dest("--gcs-port", type=_port, default=None,
         help="every vehicle sends to this one port, as PX4's GCS link sends to 14550 "
              "(QGroundControl: --gcs-port 14550; default: none, vehicle i sends to P + i)")
    g("--host", default="127.0.0.1", help="address vehicles send to (default 127.0.0.1)")
    g("--bind-host", default=None, help="address to bind (default: --host; 0.0.0.0 = all)")
    g("--seed", type=int, default=0, help="seed of sensor and GPS noise (default 0)")
    g("--control-port", type=_port, default=None,
      help="UDP control socket on 127.0.0.1 for fault injection (see sim_backend.control; "
           "default: none)")
    g("--spill", type=_floats(2, "north,east"), default=(300.0, 400.0),
      help="spill position north,east (m from origin) (default 300,400)")
    g("--sigma", type=float, default=1.0, help="sensor distance noise sigma (m) (default 1)")
    g("--sensor-rate", type=float, default=1.0, help="CHEM reading rate (Hz, sim time) (default 1)")
    g("--gps-noise", type=float, default=0.0, help="GPS position noise sigma (m) (default 0)")
    g("--layout", choices=("grid", "random"), default="grid", help="home layout (default grid)")
    g("--spacing", type=float, default=5.0, help="grid spacing of homes (m) (default 5)")
    g("--signing-key", type=_key, default=None,
      help="MAVLink 2 signing key (64 hex digits; default: none, unsigned)")
    g("--datalink-loss-action", type=int, choices=(0, 1, 2, 3), default=0,
      help="NAV_DLL_ACT: 0 off (PX4 SITL default), 1 hold, 2 RTL, 3 land (default 0)")
    g("--stream-rate", type=_stream_rate, action="append", default=[], metavar="NAME=HZ",
      help="default rate of a stream, e.g. VFR_HUD=4 or ATTITUDE=0 (repeatable; default: "
      "PX4's rates)")
    g("--duration", type=_positive(float), default=None,
      help="stop after this many wall seconds (default: run until SIGINT/SIGTERM)")


def _send_ports(args: argparse.Namespace) -> list[int | None] | None:
    if args.udpin:
        return [None] * args.count
    return None if args.gcs_port is None else [args.gcs_port] * args.count


def config_from_args(args: argparse.Namespace) -> FleetConfig:
    """FleetConfig from parsed `emulate` arguments (ValueError names the bad field)."""
    return FleetConfig(
        count=args.count, host=args.host, bind_host=args.bind_host, base_port=args.base_port,
        listen_base_port=args.listen_base_port,
        send_ports=_send_ports(args),
        origin=tuple(args.origin), layout=args.layout, spacing_m=args.spacing,
        speed_factor=args.speed_factor, lockstep=args.lockstep, spill_ne_m=tuple(args.spill),
        sigma_m=args.sigma, sensor_rate_hz=args.sensor_rate, gps_noise_m=args.gps_noise,
        seed=args.seed, signing_key=args.signing_key,
        datalink_loss_action=args.datalink_loss_action,
        stream_rates_hz=dict(args.stream_rate) or None)


_FLAGS = {
    "count": "--count", "base_port": "--base-port", "listen_base_port": "--listen-base-port",
    "send_ports": "--count/--base-port/--listen-base-port", "listen_ports": "--listen-base-port",
    "origin": "--origin", "speed_factor": "--speed-factor", "sigma_m": "--sigma",
    "sensor_rate_hz": "--sensor-rate", "gps_noise_m": "--gps-noise", "spacing_m": "--spacing",
    "stream_rates_hz": "--stream-rate",
}


def run_emulate(args: argparse.Namespace) -> int:
    """Run the fleet described by `args` until SIGINT/SIGTERM (or --duration); exit code."""
    try:
        cfg = config_from_args(args)
    except ValueError as exc:
        field = str(exc).split("=", 1)[0].removeprefix("FleetConfig.")
        flag = _FLAGS.get(field, "")
        print(f"emulate: error: {flag + ': ' if flag else ''}{exc}", file=sys.stderr)
        return 2
    stop = {"flag": False}

    def on_signal(_sig: int, _frame: object) -> None:
        stop["flag"] = True

    fleet = Fleet(cfg)
    control = None
    try:
        fleet.start()
        if args.control_port is not None:
            control = ControlServer(fleet, "127.0.0.1", args.control_port)
    except OSError as exc:
        fleet.stop()
        print(f"emulate: error: {exc}", file=sys.stderr)
        return 1
    old = [signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)]
    try:
        _announce(fleet, control)
        end = time.monotonic() + args.duration if args.duration else float("inf")
        while not stop["flag"] and time.monotonic() < end:
            if control is not None:
                control.serve_once(0.2)
            else:
                time.sleep(0.2)
    finally:
        for s, h in zip((signal.SIGINT, signal.SIGTERM), old, strict=True):
            signal.signal(s, h)
        if control is not None:
            control.close()
        fleet.stop()
    print(f"emulate: stopped after {fleet.sim_time_s:.1f} simulated seconds", flush=True)
    return 0


def _announce(fleet: Fleet, control: ControlServer | None) -> None:
    n = fleet.cfg.count
    first = fleet.endpoint(0)
    dest = fleet.send_port(0)
    print(f"emulate: {n} vehicle(s); vehicle 0 sysid {fleet.cfg.sysid_list()[0]} listens on "
          f"{first[0]}:{first[1]}, sends to {dest if dest is not None else 'last sender'}"
          + (f"; control on udp 127.0.0.1:{control.port}" if control else ""), flush=True)


def main(argv: list[str] | None = None) -> int:
    """Entry point of `python -m sim_backend`."""
    parser = argparse.ArgumentParser(prog="python -m sim_backend",
                                     description="PX4-compatible kinematic MAVLink fleet",
                                     epilog=EPILOG,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_emulate_arguments(parser)
    return run_emulate(parser.parse_args(argv))
