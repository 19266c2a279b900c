"""`mavswarm emulate` / `python -m sim_backend`: run a fleet until SIGINT/SIGTERM.

    python -m sim_backend --count 3 --speed-factor 2 --control-port 14600

Vehicle i listens on 127.0.0.1:(P + 40 + i) and sends to (P + i) (PX4's offboard-API layout,
P = --base-port, default 14540); `--listen-base-port L` moves the listen ports to L + i (needed
above 40 vehicles), `--udpin` makes every vehicle answer whoever talks to it instead of sending
to P + i, and `--gcs-port G` makes every vehicle send to G (PX4's GCS link: G = 14550 is where
QGroundControl listens). Faults through the control socket, see `sim_backend.control`.

`--autopilot ardupilot` makes the vehicles ArduCopter (`sim_backend.ardupilot`): each serves
MAVLink on TCP 127.0.0.1:(T + 10 i) as ArduPilot SITL does (T = --tcp-base-port, default
5760), its UDP port answers whoever talks to it (no unsolicited UDP unless --gcs-port), and it
is ready to arm --ready-delay simulated seconds after start.
"""

from __future__ import annotations

import argparse
import signal
import sys
import time
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # imported when used: `mavswarm --help` and mission errors stay fast
    from sim_backend.config import FleetConfig
    from sim_backend.control import ControlServer
    from sim_backend.fleet import Fleet

EPILOG = """control socket (--control-port C, UDP on 127.0.0.1, one command per datagram):
  kill I | revive I | cut I SECONDS | drop I P | sensor I fail|ok | state I | counters I | ping
  e.g.  python -c "import socket; socket.socket(2, 2).sendto(b'kill 0', ('127.0.0.1', C))"
"""


def _floats(n: int, what: str, limits: tuple[float, ...]):
    """n comma-separated finite floats, |value i| <= limits[i]."""
    def parse(text: str) -> tuple[float, ...]:
        try:
            values = tuple(float(x) for x in text.split(","))
        except ValueError:
            values = ()
        if len(values) != n or not all(abs(v) <= lim for v, lim in zip(values, limits,
                                                                        strict=True)):
            bounds = ", ".join(f"|{w}| <= {lim:g}" for w, lim in zip(what.split(","), limits,
                                                                     strict=True))
            raise argparse.ArgumentTypeError(f"expected {what} ({bounds}), got {text[:60]!r}")
        return values
    return parse


def _positive(kind: type, hi: float):
    """A number in (0, hi] of type `kind` (NaN and infinities refused)."""
    def parse(text: str):
        try:
            v = kind(text)
        except (ValueError, OverflowError):
            v = None
        if v is None or not 0 < v <= hi:
            raise argparse.ArgumentTypeError(f"expected a positive {kind.__name__} up to {hi:g}, "
                                             f"got {text[:40]!r}")
        return v
    return parse


def _nonneg(hi: float):
    """A float in [0, hi] (NaN and infinities refused)."""
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            v = float("nan")
        if not 0 <= v <= hi:
            raise argparse.ArgumentTypeError(f"expected a number in [0, {hi:g}], got "
                                             f"{text[:40]!r}")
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


def _seed(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = -1
    if not 0 <= v < 2**63:
        raise argparse.ArgumentTypeError(f"expected an integer in [0, 2^63), got {text[:40]!r}")
    return v


def _ipv4(text: str) -> str:
    """An IPv4 address literal or localhost: no name is looked up (no DNS traffic)."""
    import ipaddress

    if text == "localhost":
        return "127.0.0.1"
    try:
        return str(ipaddress.IPv4Address(text))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an IPv4 address (or localhost), got "
                                         f"{text[:40]!r}") from None


def _key_file(text: str):
    from mavswarm.signing import load_key_file

    try:
        return load_key_file(text)
    except ValueError as exc:  # names the file, never its content
        raise argparse.ArgumentTypeError(str(exc)) from None


def _key_env(text: str):
    from mavswarm.signing import load_key_env

    try:
        return load_key_env(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _stream_rate(text: str) -> tuple[str, float]:
    name, _, hz = text.partition("=")
    try:
        rate = float(hz)
    except ValueError:
        rate = -1.0
    if not name or not 0.0 <= rate <= 1000:
        raise argparse.ArgumentTypeError(f"expected NAME=HZ (0 <= HZ <= 1000), got {text[:60]!r}")
    return name.upper(), rate


def add_emulate_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the `emulate` options to `parser`."""
    g = parser.add_argument
    g("--count", type=_positive(int, 65535), default=1, help="number of vehicles (default 1)")
    g("--origin", type=_floats(3, "lat,lon,alt", (90, 180, 10_000)),
      default=(47.397742, 8.545594, 488.0),
      help="mission frame origin lat,lon,alt (deg, deg, m AMSL) (default 47.397742,8.545594,488)")
    g("--speed-factor", type=_positive(float, 1000), default=1.0,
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
    g("--host", type=_ipv4, default="127.0.0.1",
      help="IPv4 address vehicles send to (default 127.0.0.1)")
    g("--bind-host", type=_ipv4, default=None,
      help="IPv4 address to bind (default: --host; 0.0.0.0 = all)")
    g("--seed", type=_seed, default=0, help="seed of sensor and GPS noise (default 0)")
    g("--control-port", type=_port, default=None,
      help="UDP control socket on 127.0.0.1 for fault injection (see sim_backend.control; "
           "default: none)")
    g("--spill", type=_floats(2, "north,east", (1e6, 1e6)), default=(300.0, 400.0),
      help="spill position north,east (m from origin) (default 300,400)")
    g("--sigma", type=_nonneg(1e6), default=1.0,
      help="sensor distance noise sigma (m) (default 1)")
    g("--sensor-rate", type=_nonneg(1000), default=1.0,
      help="CHEM reading rate (Hz, sim time) (default 1)")
    g("--gps-noise", type=_nonneg(1000), default=0.0,
      help="GPS position noise sigma (m) (default 0)")
    g("--layout", choices=("grid", "random"), default="grid", help="home layout (default grid)")
    g("--spacing", type=_nonneg(1e5), default=5.0, help="grid spacing of homes (m) (default 5)")
    key = parser.add_mutually_exclusive_group().add_argument
    key("--signing-key-file", type=_key_file, default=None, dest="signing_key", metavar="PATH",
        help="MAVLink 2 signing: a file only you can read (chmod 600) holding 64 hex digits "
             "(default: none, unsigned)")
    key("--signing-key-env", type=_key_env, default=None, dest="signing_key", metavar="NAME",
        help="MAVLink 2 signing: an environment variable holding 64 hex digits (default: none)")
    g("--datalink-loss-action", type=int, choices=(0, 1, 2, 3), default=0,
      help="NAV_DLL_ACT: 0 off (PX4 SITL default), 1 hold, 2 RTL, 3 land (default 0)")
    g("--stream-rate", type=_stream_rate, action="append", default=[], metavar="NAME=HZ",
      help="default rate of a stream, e.g. VFR_HUD=4 or ATTITUDE=0 (repeatable; default: "
      "PX4's rates)")
    g("--autopilot", choices=("px4", "ardupilot"), default="px4",
      help="personality: px4 (default) or ardupilot (ArduCopter: modes, GUIDED, TCP per "
           "vehicle, no stream until asked)")
    g("--ready-delay", type=_nonneg(3600), default=2.0,
      help="ardupilot: simulated seconds from start until ready to arm (default 2; real "
           "ArduCopter SITL: ~41)")
    g("--tcp-base-port", type=_port, default=None,
      help="vehicle i serves MAVLink on TCP T + 10 i (default 5760 with --autopilot "
           "ardupilot, none with px4)")
    g("--duration", type=_positive(float, 1e7), default=None,
      help="stop after this many wall seconds (default: run until SIGINT/SIGTERM)")


def _send_ports(args: argparse.Namespace) -> list[int | None] | None:
    if args.udpin or (args.autopilot == "ardupilot" and args.gcs_port is None):
        return [None] * args.count
    return None if args.gcs_port is None else [args.gcs_port] * args.count


def config_from_args(args: argparse.Namespace) -> FleetConfig:
    """FleetConfig from parsed `emulate` arguments (ValueError names the bad field)."""
    from sim_backend.config import FleetConfig

    return FleetConfig(
        count=args.count, host=args.host, bind_host=args.bind_host, base_port=args.base_port,
        listen_base_port=args.listen_base_port,
        send_ports=_send_ports(args),
        origin=tuple(args.origin), layout=args.layout, spacing_m=args.spacing,
        speed_factor=args.speed_factor, lockstep=args.lockstep, spill_ne_m=tuple(args.spill),
        sigma_m=args.sigma, sensor_rate_hz=args.sensor_rate, gps_noise_m=args.gps_noise,
        seed=args.seed, signing_key=args.signing_key.secret if args.signing_key else None,
        datalink_loss_action=args.datalink_loss_action,
        stream_rates_hz=dict(args.stream_rate) or None,
        autopilot=args.autopilot, ready_delay_s=args.ready_delay,
        tcp_ports=_tcp_ports(args))


def _tcp_ports(args: argparse.Namespace) -> list[int] | None:
    base = args.tcp_base_port
    if base is None and args.autopilot == "ardupilot":
        base = 5760
    if base is None:
        return None
    ports = [base + 10 * i for i in range(args.count)]
    if ports[-1] > 65535:
        raise ValueError(f"FleetConfig.tcp_ports={base}: {args.count} vehicles 10 ports apart "
                         "exceed 65535")
    return ports


_FLAGS = {
    "count": "--count", "base_port": "--base-port", "listen_base_port": "--listen-base-port",
    "send_ports": "--count/--base-port/--listen-base-port", "listen_ports": "--listen-base-port",
    "origin": "--origin", "speed_factor": "--speed-factor", "sigma_m": "--sigma",
    "sensor_rate_hz": "--sensor-rate", "gps_noise_m": "--gps-noise", "spacing_m": "--spacing",
    "stream_rates_hz": "--stream-rate", "tcp_ports": "--tcp-base-port",
    "ready_delay_s": "--ready-delay",
}


def run_emulate(args: argparse.Namespace) -> int:
    """Run the fleet described by `args` until SIGINT/SIGTERM (or --duration); exit code."""
    from sim_backend.control import ControlServer
    from sim_backend.fleet import Fleet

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
    except OSError as exc:  # address not on this machine, port in use: bad input
        fleet.stop()
        print(f"emulate: error: cannot open the vehicle sockets ({exc})", file=sys.stderr)
        return 2
    _warn_unsigned(args)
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


def _warn_unsigned(args: argparse.Namespace) -> None:
    from mavswarm.signing import is_loopback_host

    hosts = {args.host, args.bind_host or args.host}
    if args.signing_key is None and not all(is_loopback_host(h) for h in hosts):
        print(f"emulate: warning: MAVLink signing is off and the vehicles are reachable beyond "
              f"this machine ({', '.join(sorted(hosts))}): anyone on that network can command "
              "them; use --signing-key-file (docs/twin.md, 'Signing')", file=sys.stderr)
    elif args.signing_key is not None:
        print(f"emulate: signing with key {args.signing_key.fingerprint} "
              f"({args.signing_key.source})", flush=True)


def _announce(fleet: Fleet, control: ControlServer | None) -> None:
    n = fleet.cfg.count
    first = fleet.endpoint(0)
    dest = fleet.send_port(0)
    tcp = fleet.tcp_endpoint(0)
    kind = " ArduCopter" if fleet.cfg.autopilot == "ardupilot" else ""
    print(f"emulate: {n}{kind} vehicle(s); vehicle 0 sysid "
          f"{fleet.cfg.sysid_list()[0]} listens on {first[0]}:{first[1]}, sends to "
          f"{dest if dest is not None else 'last sender'}"
          + (f", tcp {tcp[0]}:{tcp[1]} (+10 per vehicle)" if tcp else "")
          + (f"; control on udp 127.0.0.1:{control.port}" if control else ""), flush=True)


def main(argv: list[str] | None = None) -> int:
    """Entry point of `python -m sim_backend`."""
    parser = argparse.ArgumentParser(prog="python -m sim_backend",
                                     description="PX4- or ArduCopter-like kinematic MAVLink fleet",
                                     epilog=EPILOG,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_emulate_arguments(parser)
    return run_emulate(parser.parse_args(argv))
