"""The mission schema, one for `mavswarm simulate` and `mavswarm run`.

`load_mission(path)` reads a YAML file safely (`safe_yaml`: a small regular UTF-8 file, no
aliases, string keys once each) and builds frozen dataclasses; `mission_from_mapping(data)`
does the same for data from elsewhere (a sweep cell). An unknown key, a wrong type, a
non-finite or out-of-range value raises `MissionError` naming the key and the value (cut).
Every key is checked when the mission loads, also those only `mavswarm run` uses.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from mavswarm.core.channel import MAX_LATENCY_MS
from mavswarm.core.plume import Plume
from mavswarm.core.pso import PsoParams
from mavswarm.core.schemes import SchemeConfig
from mavswarm.memory import too_big
from mavswarm.safe_yaml import InputFileError, cut, load_yaml_file
from mavswarm.schema import MissionError, build, check, within
from mavswarm.signing import SigningKey, load_key_env, load_key_file

__all__ = ["Mission", "MissionError", "load_mission", "mission_from_mapping", "parse_mission"]

_check = check
MAX_AGENTS = 1_000_000
MAX_RUNS = 1_000_000
MAX_ROUNDS = 1_000_000
MAX_SEED = 2**63 - 1
MAX_MAP_M = 1e6


@dataclass(frozen=True)
class MapSpec:
    """The search area, metres: x in [0, width_m] (east), y in [0, height_m] (north)."""

    width_m: float = 640.0
    height_m: float = 600.0

    def __post_init__(self) -> None:
        within("map.width_m", self.width_m, 0, MAX_MAP_M, lo_open=True)
        within("map.height_m", self.height_m, 0, MAX_MAP_M, lo_open=True)


@dataclass(frozen=True)
class SpillSpec:
    """True spill position on the map (m). Only the world model and the metrics read it."""

    x_m: float = 400.0
    y_m: float = 300.0


@dataclass(frozen=True)
class AgentsSpec:
    """Swarm size."""

    count: int = 50

    def __post_init__(self) -> None:
        within("agents.count", self.count, 1, MAX_AGENTS)


@dataclass(frozen=True)
class SensorSpec:
    """Distance sensing: d_hat = d + N(0, sigma_m^2). `source`: vehicle (the emulator's
    chemical sensor over MAVLink) or virtual (computed in the server from the reported position;
    for autopilots without the sensor, e.g. PX4 SITL). Offline runs always use the model."""

    sigma_m: float = 1.0
    source: str = "vehicle"
    plume: Plume = field(default_factory=Plume)

    def __post_init__(self) -> None:
        within("sensor.sigma_m", self.sigma_m, 0, MAX_MAP_M)
        _check(self.source in ("vehicle", "virtual"), "sensor.source", self.source,
               "must be 'vehicle' or 'virtual'")


@dataclass(frozen=True)
class MetricsSpec:
    """Scoring: an agent has arrived within arrival_radius_m; the swarm has converged when a
    `fraction` of agents has; `stop_at_fraction` ends a run then (live missions land)."""

    arrival_radius_m: float = 10.0
    fraction: float = 0.9
    stop_at_fraction: bool = False

    def __post_init__(self) -> None:
        within("metrics.arrival_radius_m", self.arrival_radius_m, 0, MAX_MAP_M, lo_open=True)
        _check(0 < self.fraction <= 1, "metrics.fraction", self.fraction, "must be in (0, 1]")


@dataclass(frozen=True)
class OriginSpec:
    """Geodetic origin of the mission frame (map corner x = y = 0), WGS-84."""

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_m: float = 488.0

    def __post_init__(self) -> None:
        _check(-90 <= self.lat_deg <= 90, "origin.lat_deg", self.lat_deg, "must be in [-90, 90]")
        _check(-180 <= self.lon_deg <= 180, "origin.lon_deg", self.lon_deg,
               "must be in [-180, 180]")
        within("origin.alt_m", self.alt_m, -500, 10_000)  # AMSL: Dead Sea shore to 10 km


@dataclass(frozen=True)
class FlightSpec:
    """Live flight: each vehicle flies at takeoff_alt_m + index * altitude_step_m (its own
    layer, so a converging swarm cannot collide), or with `altitude_layers: N` at
    takeoff_alt_m + (index mod N) * altitude_step_m (shared layers: a real flight then needs
    horizontal separation); no layer may exceed max_alt_m (above home; 120 m, the usual legal
    ceiling; checked by `check_layers` when a mission is flown live, since the offline engine
    has no altitudes). A setpoint is reached within arrival_tolerance_m; a round waits at most
    round_timeout_s (wall clock). After start-up at least min_live_fraction of the swarm must be
    flying, or the mission lands what it has and fails. Landing is retried until every vehicle
    is confirmed landed and disarmed, for at most land_timeout_s (wall clock)."""

    takeoff_alt_m: float = 10.0
    altitude_step_m: float = 2.0
    arrival_tolerance_m: float = 1.0
    round_timeout_s: float = 10.0
    setpoint_rate_hz: float = 10.0
    heartbeat_timeout_s: float = 3.0
    connect_timeout_s: float = 20.0
    max_alt_m: float = 120.0
    altitude_layers: int | None = None
    min_live_fraction: float = 0.9
    land_timeout_s: float = 120.0

    def __post_init__(self) -> None:
        for name, hi in (("takeoff_alt_m", 1000), ("arrival_tolerance_m", 1000),
                         ("round_timeout_s", 3600), ("heartbeat_timeout_s", 3600),
                         ("connect_timeout_s", 3600), ("max_alt_m", 10000),
                         ("land_timeout_s", 3600)):
            within(f"flight.{name}", getattr(self, name), 0, hi, lo_open=True)
        within("flight.altitude_step_m", self.altitude_step_m, 0, 100)
        _check(self.setpoint_rate_hz >= 2, "flight.setpoint_rate_hz", self.setpoint_rate_hz,
               "must be >= 2 (PX4 leaves OFFBOARD below that)")
        within("flight.setpoint_rate_hz", self.setpoint_rate_hz, 2, 1000)
        if self.altitude_layers is not None:
            within("flight.altitude_layers", self.altitude_layers, 1, 1000)
        within("flight.min_live_fraction", self.min_live_fraction, 0, 1)

    def layer_alt_m(self, index: int) -> float:
        """Altitude above home of vehicle `index`'s layer."""
        k = index if self.altitude_layers is None else index % self.altitude_layers
        return self.takeoff_alt_m + k * self.altitude_step_m

    def check_layers(self, count: int) -> None:
        """Raise MissionError when the highest of `count` vehicles' layers exceeds max_alt_m."""
        layers = count if self.altitude_layers is None else min(count, self.altitude_layers)
        top = self.layer_alt_m(layers - 1)
        if top <= self.max_alt_m:
            return
        fit = (1 + int((self.max_alt_m - self.takeoff_alt_m) // self.altitude_step_m)
               if self.takeoff_alt_m <= self.max_alt_m and self.altitude_step_m > 0 else 0)
        raise MissionError(
            f"flight.max_alt_m: the top altitude layer is {top:g} m above home ({layers} layers "
            f"from {self.takeoff_alt_m:g} m, {self.altitude_step_m:g} m apart), above the "
            f"ceiling of {self.max_alt_m:g} m; only {fit} layer(s) fit: set "
            f"flight.altitude_layers <= {fit} (shared layers need horizontal separation), a "
            "smaller altitude_step_m, or a higher max_alt_m")


@dataclass(frozen=True)
class EmulateSpec:
    """The embedded emulator fleet (one vehicle per agent, on loopback); `autopilot`: the
    personality the vehicles speak (px4, or ardupilot: ArduCopter, ready to arm
    `ready_delay_s` simulated seconds after boot)."""

    speed_factor: float = 20.0
    lockstep: bool = True  # client-coupled: rounds as fast as the CPU allows
    physics_hz: float = 50.0
    gps_noise_m: float = 0.0
    autopilot: str = "px4"
    ready_delay_s: float = 2.0

    def __post_init__(self) -> None:
        _check(self.autopilot in ("px4", "ardupilot"), "vehicles.emulate.autopilot",
               self.autopilot, "must be 'px4' or 'ardupilot'")
        within("vehicles.emulate.ready_delay_s", self.ready_delay_s, 0, 3600)
        within("vehicles.emulate.speed_factor", self.speed_factor, 0, 1000, lo_open=True)
        within("vehicles.emulate.physics_hz", self.physics_hz, 0, 1000, lo_open=True)
        within("vehicles.emulate.gps_noise_m", self.gps_noise_m, 0, 1000)

    @property
    def coupled(self) -> bool:
        """The client-coupled lockstep runs (PX4 only: the ArduCopter personality needs
        simulated time to pass before it is ready and streams, so it runs in real time at
        `speed_factor`)."""
        return self.lockstep and self.autopilot == "px4"


@dataclass(frozen=True)
class ConnectSpec:
    """One real vehicle: a pymavlink- or MAVSDK-style URL, on a shared link its system id,
    and its autopilot's component id (telemetry from any other component is dropped)."""

    url: str
    sysid: int | None = None
    compid: int = 1

    def __post_init__(self) -> None:
        _check(bool(self.url.strip()), "vehicles.connect.url", self.url, "must not be empty")
        from mavswarm.twin.transport import parse_url  # lazy: the schema needs no sockets

        try:
            parse_url(self.url)
        except ValueError as exc:
            raise MissionError(f"vehicles.connect.url: {exc}") from None
        if self.sysid is not None:
            _check(1 <= self.sysid <= 255, "vehicles.connect.sysid", self.sysid,
                   "must be in [1, 255]")
        _check(1 <= self.compid <= 255, "vehicles.connect.compid", self.compid,
               "must be in [1, 255]")


@dataclass(frozen=True)
class LinkSpec:
    """The vehicle links' own impairment for schemes whose exchange the core models (bs, d2d,
    plug-ins): the companion link, lossless unless set (`mavswarm.twin.radio`). For dt the
    link is the scheme's radio: `scheme.channel` applies to it instead."""

    loss: float = 0.0
    latency_ms: float = 0.0
    jitter_ms: float = 0.0

    def __post_init__(self) -> None:
        within("vehicles.link.loss", self.loss, 0, 1)
        within("vehicles.link.latency_ms", self.latency_ms, 0, MAX_LATENCY_MS)
        within("vehicles.link.jitter_ms", self.jitter_ms, 0, self.latency_ms)


@dataclass(frozen=True)
class VehiclesSpec:
    """Where the vehicles are: `emulate` (default) or `connect` (a list of real autopilots);
    `link`: the impairment of their links for bs / d2d (null: a clean wire)."""

    emulate: EmulateSpec | None = None
    connect: tuple[ConnectSpec, ...] = ()
    link: LinkSpec | None = None

    def __post_init__(self) -> None:
        if self.emulate is not None and self.connect:
            raise MissionError("vehicles: give either 'emulate' or 'connect', not both")
        if self.emulate is None and not self.connect:  # e.g. only `link:` given
            object.__setattr__(self, "emulate", EmulateSpec())


@dataclass(frozen=True)
class Mission:
    """A whole mission. `rounds` is the round limit T; `runs`/`seed` are Monte-Carlo defaults."""

    name: str = "mission"
    seed: int = 0
    runs: int = 100
    rounds: int = 300
    map: MapSpec = field(default_factory=MapSpec)
    spill: SpillSpec = field(default_factory=SpillSpec)
    agents: AgentsSpec = field(default_factory=AgentsSpec)
    sensor: SensorSpec = field(default_factory=SensorSpec)
    pso: PsoParams = field(default_factory=PsoParams)
    scheme: SchemeConfig = field(default_factory=SchemeConfig)
    metrics: MetricsSpec = field(default_factory=MetricsSpec)
    origin: OriginSpec = field(default_factory=OriginSpec)
    flight: FlightSpec = field(default_factory=FlightSpec)
    vehicles: VehiclesSpec = field(default_factory=lambda: VehiclesSpec(emulate=EmulateSpec()))
    gcs_forward: str | None = None
    signing_key_file: str | None = None
    signing_key_env: str | None = None
    # the key itself, read from signing_key_file / signing_key_env; shows as its fingerprint
    signing: SigningKey | None = field(default=None, init=False, compare=False)

    def __post_init__(self) -> None:
        check(0 < len(self.name) <= 200 and self.name.isprintable(), "name", self.name,
              "must be 1 to 200 printable characters")
        within("rounds", self.rounds, 1, MAX_ROUNDS)
        within("runs", self.runs, 1, MAX_RUNS)
        within("seed", self.seed, 0, MAX_SEED)
        _check(0 <= self.spill.x_m <= self.map.width_m, "spill.x_m", self.spill.x_m,
               f"must lie on the map [0, {self.map.width_m}]")
        _check(0 <= self.spill.y_m <= self.map.height_m, "spill.y_m", self.spill.y_m,
               f"must lie on the map [0, {self.map.height_m}]")
        if self.scheme.k is not None:
            _check(self.scheme.k < max(self.agents.count, 2), "scheme.k", self.scheme.k,
                   f"must be < agents.count ({self.agents.count})")
        if self.scheme.kind == "dt" and self.vehicles.link is not None:
            raise MissionError("vehicles.link: for scheme dt each vehicle link is the scheme's "
                               "radio: set scheme.channel (loss, latency_ms, jitter_ms) instead")
        ch = self.scheme.channel
        if self.scheme.kind != "dt" and (ch.latency_ms or ch.jitter_ms):
            key = "latency_ms" if ch.latency_ms else "jitter_ms"
            raise MissionError(f"scheme.channel.{key}: delays dt's live vehicle links only; for "
                               f"{cut(self.scheme.kind, 40)} set vehicles.link.{key} (the "
                               "companion link)")
        self._check_memory()
        if self.gcs_forward is not None:
            _check_url("gcs_forward", self.gcs_forward)
        object.__setattr__(self, "signing", self._load_signing_key())
        if self.vehicles.connect:
            _check(len(self.vehicles.connect) == self.agents.count, "vehicles.connect",
                   len(self.vehicles.connect), f"must list agents.count ({self.agents.count}) "
                   "vehicles")
            # a mission naming real vehicles is a flight plan: its layers are checked at
            # load (an emulated or offline mission is checked when it is flown live)
            self.flight.check_layers(self.agents.count)

    def _check_memory(self, runs: int | None = None) -> None:
        why = too_big(self.agents.count, self.runs if runs is None else runs, self.rounds,
                      self.scheme.kind, self.scheme.k)
        if why is not None:
            raise MissionError(f"agents.count, runs, rounds: {why}")

    def check_memory(self, runs: int) -> None:
        """MissionError unless `runs` runs of this mission fit in this machine's memory."""
        self._check_memory(runs)

    def _load_signing_key(self) -> SigningKey | None:
        if self.signing_key_file is not None and self.signing_key_env is not None:
            raise MissionError("signing_key_file, signing_key_env: give one, not both")
        try:
            if self.signing_key_file is not None:
                return load_key_file(self.signing_key_file)
            if self.signing_key_env is not None:
                return load_key_env(self.signing_key_env)
        except ValueError as exc:  # InputFileError too; the message never holds the key
            key = "signing_key_file" if self.signing_key_file is not None else "signing_key_env"
            raise MissionError(f"{key}: {exc}") from None
        return None

    @property
    def spill_m(self) -> tuple[float, float]:
        """The true spill (x, y) in metres; for the world model and metrics only."""
        return (self.spill.x_m, self.spill.y_m)

    @property
    def size_m(self) -> tuple[float, float]:
        """(width, height) of the map in metres."""
        return (self.map.width_m, self.map.height_m)


def _check_url(key: str, url: str) -> None:
    from mavswarm.twin.transport import parse_url  # lazy: the schema needs no sockets

    _check(bool(url.strip()), key, url, "must not be empty")
    try:
        parse_url(url)
    except ValueError as exc:
        raise MissionError(f"{key}: {exc}") from None


INLINE_KEY = ("signing_key: a key written into the mission is not accepted (missions are "
              "shared and copied into results); put it in a file only you can read "
              "(signing_key_file:) or an environment variable (signing_key_env:)")


def mission_from_mapping(data: object, source: str = "mission",
                         base_dir: str | Path | None = None) -> Mission:
    """Build a Mission from plain data (a YAML mapping, a sweep cell). `base_dir`: where a
    relative signing_key_file lives (the mission file's folder). Errors start with `source`."""
    try:
        return _from_mapping(data, base_dir)
    except MissionError as exc:
        raise MissionError(f"{source}: {exc}") from None


def parse_mission(data: object) -> Mission:
    """Build a Mission from already-loaded YAML data (errors name the key only)."""
    return _from_mapping(data, None)


def _from_mapping(data: object, base_dir: str | Path | None) -> Mission:
    if isinstance(data, dict):
        if "signing_key" in data:
            raise MissionError(INLINE_KEY)
        data = _normalise_connect(dict(data))
        keyfile = data.get("signing_key_file")
        if isinstance(keyfile, str) and base_dir is not None and keyfile.strip():
            data["signing_key_file"] = str(Path(base_dir) / Path(keyfile).expanduser())
    return build(Mission, data, "")


def _normalise_connect(data: dict) -> dict:
    vehicles = data.get("vehicles")
    if isinstance(vehicles, dict) and isinstance(vehicles.get("connect"), list):
        vehicles = dict(vehicles)
        vehicles["connect"] = [{"url": c} if isinstance(c, str) else c for c in vehicles["connect"]]
        data["vehicles"] = vehicles
    return data


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission YAML file; every error names the file and the key."""
    p = Path(path)
    try:
        data = load_yaml_file(p)
    except InputFileError as exc:
        raise MissionError(str(exc)) from None
    return mission_from_mapping(data, str(p), p.parent)
