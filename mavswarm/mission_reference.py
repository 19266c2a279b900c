"""The reference of every mission key, generated from the schema (`mavswarm mission`).

Types and defaults are read from the schema's dataclasses (`mavswarm.mission.Mission` and the
core's parameter classes); units from the key's unit suffix (`_m`, `_s`, `_hz`, ...); the
allowed values and meaning of each key live in `KEYS` below. `tests/test_mission_reference.py`
fails when a schema key has no entry here, an entry names no key, `docs/mission.md` differs from
`render()`, or the schema accepts a value an entry says is not allowed.

Regenerate the docs with `mavswarm mission --reference --out docs/mission.md`.
"""

from __future__ import annotations

import dataclasses
import sys
import types
import typing
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from mavswarm.mission import Mission, MissionError, load_mission


@dataclass(frozen=True)
class Doc:
    """What a key does, what it allows, and values the schema must reject (checked in tests)."""

    meaning: str
    allowed: str = "any"
    bad: tuple[object, ...] = ()


GT0 = ("> 0", (0, -1.5))
GE0 = (">= 0", (-1,))


def _d(meaning: str, rule: tuple[str, tuple] | str = "any", bad: tuple = ()) -> Doc:
    if isinstance(rule, tuple):
        return Doc(meaning, rule[0], rule[1])
    return Doc(meaning, rule, bad)


KEYS: dict[str, Doc] = {
    "name": _d("mission name, shown in titles and outputs"),
    "seed": _d("seed of all randomness: a run's result depends only on (mission, seed, run "
               "index); recorded in every output", GE0),
    "runs": _d("Monte-Carlo runs of `mavswarm simulate` (`--runs` overrides)", ">= 1", (0,)),
    "rounds": _d("round limit T of a run (offline and live)", ">= 1", (0,)),
    "map.width_m": _d("search area width, x east from the origin corner", GT0),
    "map.height_m": _d("search area height, y north from the origin corner", GT0),
    "spill.x_m": _d("true spill x; read only by the world model and the metrics",
                    "0 .. map.width_m", (-1, 1e9)),
    "spill.y_m": _d("true spill y; read only by the world model and the metrics",
                    "0 .. map.height_m", (-1, 1e9)),
    "agents.count": _d("swarm size I (live: one vehicle each); agents start uniformly at "
                       "random on the map", ">= 1", (0,)),
    "sensor.sigma_m": _d("distance sensing noise: d_hat = d + N(0, sigma^2)", GE0),
    "sensor.source": _d("live reading: `vehicle` (the emulator's chemical sensor over MAVLink) "
                        "or `virtual` (computed in the server from the reported position, for "
                        "autopilots without the sensor, e.g. PX4 SITL); offline runs always use "
                        "the model", "vehicle | virtual", ("camera",)),
    "sensor.plume.q_g_s": _d("plume source strength Q in C = Q / (4 pi D d)", GT0),
    "sensor.plume.d_m2_s": _d("plume diffusivity D in C = Q / (4 pi D d)", GT0),
    "sensor.plume.floor_m": _d("distance below which the concentration is capped at C(floor), "
                               "so the model stays finite at the source", GT0),
    "pso.c1": _d("cognitive weight c1 (toward the agent's personal best)"),
    "pso.c2": _d("social weight c2 (toward the best reading heard)"),
    "pso.inertia": _d("inertia w in v <- w v + ...; the paper's formula has w = 1"),
    "pso.v_max_m": _d("maximum move per round; |v| is clamped by rescaling", GT0),
    "pso.random": _d("how r1, r2 are drawn per agent and round: `uniform` one U(0,1) scalar "
                     "each, `uniform2` per axis, `normal` the paper's literal N^2 (does not "
                     "converge; kept for comparison)", "uniform | uniform2 | normal",
                     ("gauss",)),
    "scheme.kind": _d("networking scheme: `dt` digital twins on the edge server (2I per "
                      "round), `bs` K inquiries via the base station (4 per inquiry), `d2d` "
                      "neighbours within radius_m (2 per inquiry)", "dt | bs | d2d",
                      ("mesh",)),
    "scheme.radius_m": _d("d2d coverage radius r", GT0),
    "scheme.k": _d("bs inquiries per agent per round; null = every other agent",
                   "null or 1 .. agents.count - 1", (0, 50)),
    "scheme.budget_per_round": _d("per-round cap on transmissions: bs lowers K, dt serves at "
                                  "most cap/(2 retries) agents, d2d serves cap/2 inquiries; null "
                                  "= none", "null or >= 0", (-1,)),
    "scheme.budget_total": _d("total transmissions of a run: it stops when its next round "
                              "would exceed this; null = none", "null or >= 0", (-1,)),
    "scheme.channel.loss": _d("probability that one transmission is lost (still spent)",
                              "0 .. 1", (-0.1, 1.5)),
    "scheme.channel.retries": _d("dt only: tries per leg (uplink report, downlink move) within "
                                 "a round, each a transmission; a leg is lost if all fail "
                                 "(p = loss^retries)", "1 .. 16", (0, 17, 2.5)),
    "scheme.params": _d("a plug-in scheme's own parameters (a mapping, validated by the "
                        "scheme; see docs/schemes.md); null for d2d / bs / dt",
                        "null or a mapping"),
    "scheme.channel.d2d_edge_loss": _d("d2d only: loss at the edge of the radius, growing as "
                                       "(d / r)^2 from `loss`; null = constant `loss`",
                                       "null or 0 .. 1", (2.0,)),
    "metrics.arrival_radius_m": _d("an agent has arrived within this distance of the spill",
                                   GT0),
    "metrics.fraction": _d("target fraction of agents within the radius: the swarm has "
                           "converged (names the outputs' `*_to_<fraction>pct` columns)",
                           "0 < f <= 1", (0, 1.5)),
    "metrics.stop_at_fraction": _d("end a run once the target fraction is reached (live "
                                   "missions then land)", "true | false", ("yes",)),
    "origin.lat_deg": _d("latitude of the mission frame's corner (0, 0), WGS-84",
                         "-90 .. 90", (91,)),
    "origin.lon_deg": _d("longitude of the mission frame's corner (0, 0), WGS-84",
                         "-180 .. 180", (181,)),
    "origin.alt_m": _d("altitude AMSL of the mission frame's origin (the emulator's ground)"),
    "flight.takeoff_alt_m": _d("live: altitude of vehicle 0's layer above its home", GT0),
    "flight.altitude_step_m": _d("live: vehicle i flies at takeoff_alt_m + i * "
                                 "altitude_step_m (its own layer: no collisions)", GE0),
    "flight.arrival_tolerance_m": _d("live: a setpoint counts as reached within this distance",
                                     GT0),
    "flight.round_timeout_s": _d("live: wall-clock wait for fresh reports; a vehicle still "
                                 "moving then is stale for the round", GT0),
    "flight.setpoint_rate_hz": _d("live: setpoint re-stream rate (PX4 leaves OFFBOARD below "
                                  "2 Hz); fleets over 200 vehicles re-stream at 2000/count Hz, "
                                  "never below 2.5 Hz", ">= 2", (1.0,)),
    "flight.heartbeat_timeout_s": _d("live: a vehicle silent this long is lost", GT0),
    "flight.connect_timeout_s": _d("live: wait for every vehicle's first heartbeat", GT0),
    "flight.max_alt_m": _d("live: ceiling above home; a mission whose top altitude layer "
                           "exceeds it is refused at load when vehicles.connect names the "
                           "vehicles, else when it is flown (exit 2, says how many layers "
                           "fit)", "0 < h <= 10000", (0, 20000)),
    "flight.altitude_layers": _d("live: vehicles cycle through this many layers (shared layers "
                                 "need horizontal separation in a real flight); null = one "
                                 "layer per vehicle", "null or 1 .. 1000", (0, 1001)),
    "flight.min_live_fraction": _d("live: below this fraction of the swarm ready after start-up "
                                   "the mission lands what flew and exits non-zero",
                                   "0 .. 1", (-0.1, 1.5)),
    "flight.land_timeout_s": _d("live: how long landing is retried until every vehicle is "
                                "confirmed landed and disarmed", "0 < t <= 3600", (0, 4000)),
    "vehicles.emulate": _d("fly the embedded PX4-like emulator, one vehicle per agent on "
                           "loopback (the default); give either `emulate` or `connect`"),
    "vehicles.emulate.speed_factor": _d("emulator: simulated seconds per wall second (real-time "
                                        "mode, lockstep: false)", GT0),
    "vehicles.emulate.lockstep": _d("emulator: client-coupled lockstep, simulated time jumps "
                                    "through each round as the physics needs (rounds bounded "
                                    "by CPU, not flight); false: real time x speed_factor",
                                    "true | false", ("fast",)),
    "vehicles.emulate.physics_hz": _d("emulator: physics steps per simulated second", GT0),
    "vehicles.emulate.gps_noise_m": _d("emulator: GPS position noise sigma", GE0),
    "vehicles.emulate.autopilot": _d("emulator: the autopilot the vehicles behave as: `px4` "
                                     "or `ardupilot` (ArduCopter's identity, modes, GUIDED, "
                                     "no stream until asked; runs in real time at "
                                     "speed_factor: lockstep is PX4's)", "px4 | ardupilot",
                                     ("inav",)),
    "vehicles.emulate.ready_delay_s": _d("emulator, ardupilot: simulated seconds from boot "
                                         "until ready to arm (ArduCopter SITL: ~41 s)",
                                         ("0 .. 3600", (-1, 3601))),
    "vehicles.connect": _d("real autopilots instead of the emulator: one entry per agent, a URL "
                           "string or {url, sysid}", "list of agents.count entries"),
    "vehicles.connect[].url": _d("pymavlink-style link URL: udpin:, udpout:, tcp:, or a serial "
                                 "device /dev/ttyUSB0,57600", "a valid link URL",
                                 ("bogus://x",)),
    "vehicles.connect[].sysid": _d("MAVLink system id on a shared link (a radio or "
                                   "mavlink-router); null = learnt from the first heartbeat",
                                   "null or 1 .. 255", (0, 256)),
    "vehicles.connect[].compid": _d("component id of the vehicle's autopilot: telemetry from "
                                    "other components is dropped (counted)", "1 .. 255",
                                    (0, 256)),
    "gcs_forward": _d("mirror all traffic to a ground station URL, e.g. "
                      "`udpout:127.0.0.1:14550` (QGroundControl); null = off",
                      "null or a link URL"),
    "signing_key_file": _d("MAVLink 2 signing: a file only you can read (mode 0600) holding the "
                           "key as 64 hex digits (relative to the mission's folder); the key is "
                           "never written to any output, only its fingerprint; null = unsigned",
                           "null or a private regular file", ("/nonexistent/key",)),
    "signing_key_env": _d("MAVLink 2 signing: the environment variable holding the key as 64 "
                          "hex digits (instead of signing_key_file); null = unsigned",
                          "null or a set variable", ("MAVSWARM_NO_SUCH_VARIABLE_SET",)),
}

UNITS = (("_m2_s", "m^2/s"), ("_g_s", "g/s"), ("_m_s", "m/s"), ("_hz", "Hz"), ("_deg", "deg"),
         ("_m", "m"), ("_s", "s"))
UNIT_OVERRIDES = {"pso.v_max_m": "m per round", "scheme.budget_per_round": "transmissions",
                  "scheme.budget_total": "transmissions", "rounds": "rounds",
                  "flight.altitude_step_m": "m", "origin.alt_m": "m AMSL",
                  "vehicles.emulate.speed_factor": "x real time"}


@dataclass(frozen=True)
class Key:
    """One mission key as the schema defines it."""

    path: str
    type: str
    default: object
    has_default: bool = True

    @property
    def unit(self) -> str:
        """Unit from the override table or the key's suffix; '' if none."""
        if self.path in UNIT_OVERRIDES:
            return UNIT_OVERRIDES[self.path]
        leaf = self.path.rsplit(".", 1)[-1]
        return next((u for suffix, u in UNITS if leaf.endswith(suffix)), "")


def _type_name(tp: object) -> str:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return " or ".join(_type_name(a) for a in args) + " or null"
    if origin is tuple:
        return "list"
    if dataclasses.is_dataclass(tp):
        return "section"
    return {bool: "boolean", int: "integer", float: "number", str: "string"}.get(tp, str(tp))


def _section(tp: object) -> type | None:
    """The dataclass inside a hint (`X`, `X | None` or `tuple[X, ...]`), else None."""
    if dataclasses.is_dataclass(tp):
        return tp  # type: ignore[return-value]
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType, tuple):
        inner = [a for a in typing.get_args(tp) if dataclasses.is_dataclass(a)]
        return inner[0] if inner else None
    return None


def schema_keys(cls: type = Mission, default: object = None, prefix: str = "") -> Iterator[Key]:
    """Every key of the schema, depth first, with its type and the default `Mission()` has."""
    default = cls() if default is None and prefix == "" else default
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        path = f"{prefix}{f.name}"
        tp = hints[f.name]
        has = default is not None and hasattr(default, f.name)
        value = getattr(default, f.name) if has else None
        sub = _section(tp)
        is_list = typing.get_origin(tp) is tuple
        if sub is not None and not is_list:
            if typing.get_origin(tp) in (typing.Union, types.UnionType):
                yield Key(path, "section or null", "{}" if value is not None else None, has)
            yield from schema_keys(sub, value if value is not None else _try_default(sub),
                                   f"{path}.")
        elif sub is not None:
            yield Key(path, "list", list(value) if value is not None else [], has)
            yield from schema_keys(sub, None, f"{path}[].")
        elif has:
            yield Key(path, _type_name(tp), value)
        else:  # inside a list entry: the field's own default, if any
            yield Key(path, _type_name(tp), None if f.default is dataclasses.MISSING
                      else f.default, f.default is not dataclasses.MISSING)


def _try_default(cls: type) -> object | None:
    try:
        return cls()
    except TypeError:  # a section with required keys (vehicles.connect entries)
        return None


def fmt(value: object) -> str:
    """A value as YAML would write it."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list | tuple):
        return "[" + ", ".join(fmt(v) for v in value) + "]"
    return str(value)


def render() -> str:
    """docs/mission.md: every key with type, unit, default, allowed values and meaning."""
    lines = [
        "# Mission reference",
        "",
        "<!-- generated by `mavswarm mission --reference --out docs/mission.md` from the schema"
        " (mavswarm/mission.py, mavswarm/mission_reference.py); do not edit by hand -->",
        "",
        "One schema for `mavswarm simulate` and `mavswarm run`. Every key is optional (except "
        "`url` in a `vehicles.connect` entry); an unknown key, a wrong type or a value outside "
        "*allowed* is refused with an error naming the key and the value (exit code 2). "
        "`missions/spill_search.yaml` shows every key. Check a file with "
        "`mavswarm mission FILE`.",
        "",
    ]
    section = None
    keys = list(schema_keys())
    for key in [k for k in keys if "." not in k.path] + [k for k in keys if "." in k.path]:
        top = key.path.split(".")[0] if "." in key.path else "top level"
        if top != section:
            if section is not None:
                lines.append("")
            section = top
            lines += [f"## {section}", "", "| key | type | unit | default | allowed | meaning |",
                      "|---|---|---|---|---|---|"]
        doc = KEYS.get(key.path, Doc("**undocumented**"))
        default = f"`{fmt(key.default)}`" if key.has_default else "(required)"
        cells = (f"`{key.path}`", key.type, key.unit, default, doc.allowed, doc.meaning)
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    lines.append("")
    return "\n".join(lines)


def flatten(data: object, prefix: str = "") -> dict[str, object]:
    """A nested mapping as {dotted.key: leaf value}; lists stay leaves."""
    if not isinstance(data, dict):
        return {prefix.rstrip("."): data}
    out: dict[str, object] = {}
    for k, v in data.items():
        if isinstance(v, dict) and v:
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def effective(mission: Mission) -> list[tuple[str, object, bool]]:
    """(key, value, is the default) for every key of `mission`."""
    from mavswarm.twin.results import _jsonable

    values = flatten(_jsonable(mission))
    defaults = flatten(_jsonable(Mission()))
    return [(k, v, defaults.get(k, object()) == v) for k, v in values.items()]


SECRET_KEYS = ("signing_key", "signing_key_file", "signing_key_env")


def _shown(key: str, value: object) -> str:
    """A value for printing; secrets are never shown."""
    if key in SECRET_KEYS and value is not None:
        return "(set, not shown)"
    return fmt(value)


def run_mission_command(file: Path | None, reference: bool, out: Path | None) -> int:
    """`mavswarm mission [FILE] [--reference] [--out PATH]`; returns the exit code."""
    if reference == (file is not None):
        print("mavswarm: error: mission: give a mission FILE to check, or --reference",
              file=sys.stderr)
        return 2
    if reference:
        text = render()
        what = "the mission reference"
    else:
        try:
            mission = load_mission(file)
        except MissionError as exc:
            print(f"mavswarm: error: {exc}", file=sys.stderr)
            return 2
        rows = effective(mission)
        width = max(len(k) for k, _, _ in rows)
        text = "".join(f"{k:<{width}}  {_shown(k, v)}{'' if is_default else '   (set)'}\n"
                       for k, v, is_default in rows)
        what = f"{file}: valid, {sum(not d for _, _, d in rows)} of {len(rows)} keys set"
    if out is None:
        sys.stdout.write(text)
        if not reference:
            print(what)
        return 0
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(f".{out.name}.tmp")
        tmp.write_text(text)
        tmp.replace(out)
    except OSError as exc:
        print(f"mavswarm: error: --out {out}: {exc.strerror}", file=sys.stderr)
        return 2
    print(f"wrote {out}: {what}")
    return 0
