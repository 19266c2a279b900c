"""FleetConfig: everything a fleet needs, validated once (errors name the field and value).

Ports follow PX4 SITL's offboard/API link: vehicle i sends to host:(base_port + i) and listens
on (listen_base_port + i), listen_base_port defaulting to base_port + 40; sockets bind to
`bind_host` (default `host`; e.g. "0.0.0.0" to serve another machine). Explicit
`listen_ports` (0 = OS-chosen) and `send_ports` (None entry = udpin: answer whoever last sent
a valid MAVLink message) override the layout. `peer_only`: vehicle i accepts datagrams only
from host:send_ports[i] and never sends anywhere else (the twin server's embedded fleet).
Homes are north/east metres from `origin`:
explicit `homes_ne_m`, or `layout` "grid" (rows of ceil(sqrt(N)) vehicles `spacing_m` apart,
starting at the origin and growing north and east) or "random" (uniform in
[0, area_m[0]] x [0, area_m[1]] north/east, seeded by `seed`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mavswarm.core.plume import Plume
from mavswarm.geodesy import Origin
from sim_backend.streams import DEFAULT_RATES_HZ, STREAMS

STREAM_NAMES = {cls.msgname: mid for mid, (cls, _) in STREAMS.items()}
STREAM_NAMES["CHEM"] = 251


def _fail(name: str, value: object, why: str) -> None:
    raise ValueError(f"FleetConfig.{name}={value!r}: {why}")


def _check_port(name: str, value: object, allow_zero: bool = False) -> None:
    lo = 0 if allow_zero else 1
    if not isinstance(value, int) or isinstance(value, bool) or not lo <= value <= 65535:
        _fail(name, value, f"must be an integer port in [{lo}, 65535]")


@dataclass(frozen=True)
class FleetConfig:
    """Configuration of a fleet of emulated PX4 vehicles (see module docstring for ports)."""

    count: int = 1
    host: str = "127.0.0.1"
    bind_host: str | None = None  # address the sockets bind to (default: host)
    base_port: int = 14540
    listen_base_port: int | None = None
    listen_ports: list[int] | None = None
    send_ports: list[int | None] | None = None
    sysids: list[int] | None = None
    origin: tuple[float, float, float] = (47.397742, 8.545594, 488.0)
    homes_ne_m: np.ndarray | list | None = None
    layout: str = "grid"
    spacing_m: float = 5.0
    area_m: tuple[float, float] = (100.0, 100.0)
    speed_factor: float = 1.0
    lockstep: bool = False
    coupled: bool = False  # lockstep coupled to the client's rounds (`Fleet.advance_round`)
    control_port: int | None = None  # coupled: the only host port whose ADVANCE datagrams count
    physics_hz: float = 50.0
    cruise_speed_m_s: float = 5.0
    spill_ne_m: tuple[float, float] = (300.0, 400.0)
    plume: Plume = field(default_factory=Plume)
    sigma_m: float = 1.0
    sensor_rate_hz: float = 1.0
    gps_noise_m: float = 0.0
    seed: int = 0
    signing_key: bytes | None = field(default=None, repr=False)  # a secret: never printed
    stream_rates_hz: dict | None = None
    datalink_loss_action: int = 0  # NAV_DLL_ACT default: 0 off (PX4 SITL), 1 hold, 2 RTL, 3 land
    peer_only: bool = False  # vehicle i talks only to host:send_ports[i] (an embedded fleet)

    def __post_init__(self) -> None:
        if not isinstance(self.count, int) or self.count < 1:
            _fail("count", self.count, "must be an integer >= 1")
        _check_port("base_port", self.base_port)
        if self.listen_base_port is not None:
            _check_port("listen_base_port", self.listen_base_port)
        try:
            Origin(*self.origin)
        except (TypeError, ValueError) as exc:
            _fail("origin", self.origin, str(exc))
        for name in ("speed_factor", "physics_hz", "cruise_speed_m_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                _fail(name, v, "must be a positive number")
        if self.physics_hz > 1000:
            _fail("physics_hz", self.physics_hz, "must be <= 1000")
        for name in ("sigma_m", "sensor_rate_hz", "gps_noise_m", "spacing_m"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                _fail(name, v, "must be a non-negative number")
        if self.layout not in ("grid", "random"):
            _fail("layout", self.layout, "must be 'grid' or 'random'")
        if self.signing_key is not None and (
                not isinstance(self.signing_key, bytes) or len(self.signing_key) != 32):
            _fail("signing_key", f"<{type(self.signing_key).__name__} not shown>",
                  "must be 32 bytes")
        if self.coupled and not self.lockstep:
            _fail("coupled", self.coupled, "needs lockstep=True")
        if self.control_port is not None:
            _check_port("control_port", self.control_port)
        if self.datalink_loss_action not in (0, 1, 2, 3):
            _fail("datalink_loss_action", self.datalink_loss_action, "must be 0, 1, 2 or 3")
        self._check_lists()
        if self.peer_only and any(p is None for p in self.sends()):
            _fail("peer_only", True, "needs a send port for every vehicle")
        self.rates_hz()
        self.homes()

    def _check_lists(self) -> None:
        for name in ("listen_ports", "send_ports", "sysids"):
            v = getattr(self, name)
            if v is not None and len(v) != self.count:
                _fail(name, v, f"needs {self.count} entries (count)")
        for p in self.listen_ports or []:
            _check_port("listen_ports", p, allow_zero=True)
        for p in self.send_ports or []:
            if p is not None:
                _check_port("send_ports", p)
        for s in self.sysids or []:
            if not isinstance(s, int) or not 1 <= s <= 255:
                _fail("sysids", s, "entries must be integers in [1, 255]")
        listen = [p for p in self.listen() if p]
        if len(set(listen)) != len(listen):
            _fail("listen_ports", listen, "must be distinct")
        clash = set(listen) & {p for p in self.sends() if p}
        if clash:
            _fail("send_ports", sorted(clash)[:5],
                  "collide with listen ports (PX4 layout holds 40 vehicles; "
                  "set listen_base_port or explicit ports)")
        if max(listen, default=0) > 65535 or max(
                (p for p in self.sends() if p), default=0) > 65535:
            _fail("base_port", self.base_port, "port range exceeds 65535 for this count")

    def bind_address(self) -> str:
        """Address the vehicle sockets bind to."""
        return self.host if self.bind_host is None else self.bind_host

    def listen(self) -> list[int]:
        """Listen port of every vehicle (0 = OS-chosen)."""
        if self.listen_ports is not None:
            return list(self.listen_ports)
        base = self.base_port + 40 if self.listen_base_port is None else self.listen_base_port
        return [base + i for i in range(self.count)]

    def sends(self) -> list[int | None]:
        """Destination port of every vehicle (None = udpin)."""
        if self.send_ports is not None:
            return list(self.send_ports)
        return [self.base_port + i for i in range(self.count)]

    def sysid_list(self) -> list[int]:
        """System id of every vehicle (default (i mod 254) + 1)."""
        return list(self.sysids) if self.sysids is not None else [
            i % 254 + 1 for i in range(self.count)]

    def homes(self) -> np.ndarray:
        """(N, 2) north/east home of every vehicle, metres from the origin."""
        n = self.count
        if self.homes_ne_m is not None:
            h = np.asarray(self.homes_ne_m, dtype=float)
            if h.shape != (n, 2) or not np.all(np.isfinite(h)):
                _fail("homes_ne_m", h.shape, f"must be a finite ({n}, 2) array")
            return h
        if self.layout == "random":
            rng = np.random.default_rng([self.seed, 0x484F4D45])
            return rng.uniform(0.0, 1.0, (n, 2)) * np.asarray(self.area_m, dtype=float)
        cols = math.ceil(math.sqrt(n))
        k = np.arange(n)
        return np.c_[(k // cols) * self.spacing_m, (k % cols) * self.spacing_m]

    def rates_hz(self) -> dict[int, float]:
        """Default stream rate (Hz) per message id after `stream_rates_hz` overrides."""
        rates = dict(DEFAULT_RATES_HZ)
        rates[251] = float(self.sensor_rate_hz)
        for key, hz in (self.stream_rates_hz or {}).items():
            mid = STREAM_NAMES.get(key, key) if isinstance(key, str) else key
            if mid not in rates:
                _fail("stream_rates_hz", key, f"unknown stream; known: {sorted(STREAM_NAMES)}")
            if not (isinstance(hz, (int, float)) and math.isfinite(hz) and hz >= 0):
                _fail("stream_rates_hz", {key: hz}, "rate must be a non-negative number")
            rates[mid] = float(hz)
        return rates
