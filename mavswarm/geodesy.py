"""Geodesy, in one place: PX4's MapProjection (local tangent plane) and the mission frame.

Used by both sides: the twin server (`mavswarm.twin`, against real autopilots with no emulator
present) and the emulator (`sim_backend`, which depends on `mavswarm`, never the reverse).

Local frame: **north, east, up** metres from an origin `(lat_deg, lon_deg, alt_m)`.
Horizontal coordinates use the azimuthal equidistant projection on a sphere of radius
6 371 000 m, the projection PX4's `MapProjection` uses for its local frames;
`up_m = alt_m - origin alt` (no curvature drop, fine for the few-kilometre maps of a swarm
mission). The great-circle angle is computed with
the haversine form, so positions round-trip to well under a millimetre at any range used here.

All functions are pure numpy and vectorised: inputs broadcast against each other and outputs
have the broadcast shape (`latlon_to_ne_scalar` is the plain-float form for one point, for hot
per-message paths). Altitudes are AMSL metres; angles in degrees.

Mission frame: x east, y north, metres from the mission origin (the map corner); every
vehicle's position comes from GLOBAL_POSITION_INT (lat/lon), never from its own
LOCAL_POSITION_NED, whose origin differs per PX4 instance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

EARTH_RADIUS_M = 6_371_000.0
_EPS = 1e-15


@dataclass(frozen=True)
class Origin:
    """Geodetic origin of a local frame: latitude, longitude (deg) and altitude AMSL (m)."""

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.lat_deg) and -90.0 < self.lat_deg < 90.0):
            raise ValueError(f"origin lat_deg must be in (-90, 90), got {self.lat_deg!r}")
        if not (np.isfinite(self.lon_deg) and -180.0 <= self.lon_deg <= 180.0):
            raise ValueError(f"origin lon_deg must be in [-180, 180], got {self.lon_deg!r}")
        if not np.isfinite(self.alt_m):
            raise ValueError(f"origin alt_m must be finite, got {self.alt_m!r}")


OriginLike = Origin | tuple[float, float, float] | tuple[float, float]


def as_origin(origin: OriginLike) -> Origin:
    """Accept an `Origin` or a `(lat_deg, lon_deg[, alt_m])` tuple."""
    return origin if isinstance(origin, Origin) else Origin(*map(float, origin))


def latlon_to_ne(
    lat_deg: np.ndarray | float, lon_deg: np.ndarray | float, origin: OriginLike
) -> tuple[np.ndarray, np.ndarray]:
    """North and east metres of `lat_deg`, `lon_deg` from `origin` (any broadcastable shapes)."""
    o = as_origin(origin)
    lat0, lon0 = np.radians(o.lat_deg), np.radians(o.lon_deg)
    lat = np.radians(np.asarray(lat_deg, dtype=float))
    dlon = np.radians(np.asarray(lon_deg, dtype=float)) - lon0
    hav = np.sin((lat - lat0) / 2.0) ** 2 + np.cos(lat0) * np.cos(lat) * np.sin(dlon / 2.0) ** 2
    c = 2.0 * np.arcsin(np.sqrt(np.clip(hav, 0.0, 1.0)))
    sin_c = np.sin(c)
    k = np.where(np.abs(sin_c) < _EPS, 1.0, c / np.where(np.abs(sin_c) < _EPS, 1.0, sin_c))
    north = k * (np.cos(lat0) * np.sin(lat) - np.sin(lat0) * np.cos(lat) * np.cos(dlon))
    east = k * np.cos(lat) * np.sin(dlon)
    return north * EARTH_RADIUS_M, east * EARTH_RADIUS_M


def latlon_to_ne_scalar(lat_deg: float, lon_deg: float, origin: Origin) -> tuple[float, float]:
    """`latlon_to_ne` for one point with plain floats (same formula, ~20x faster per call)."""
    lat0, lon0 = math.radians(origin.lat_deg), math.radians(origin.lon_deg)
    lat = math.radians(lat_deg)
    dlon = math.radians(lon_deg) - lon0
    hav = math.sin((lat - lat0) / 2.0) ** 2 + (
        math.cos(lat0) * math.cos(lat) * math.sin(dlon / 2.0) ** 2)
    c = 2.0 * math.asin(math.sqrt(min(max(hav, 0.0), 1.0)))
    sin_c = math.sin(c)
    k = 1.0 if abs(sin_c) < _EPS else c / sin_c
    north = k * (math.cos(lat0) * math.sin(lat) - math.sin(lat0) * math.cos(lat) * math.cos(dlon))
    east = k * math.cos(lat) * math.sin(dlon)
    return north * EARTH_RADIUS_M, east * EARTH_RADIUS_M


def ne_to_latlon(
    north_m: np.ndarray | float, east_m: np.ndarray | float, origin: OriginLike
) -> tuple[np.ndarray, np.ndarray]:
    """Latitude and longitude (deg) of the point `north_m`, `east_m` from `origin`."""
    o = as_origin(origin)
    lat0, lon0 = np.radians(o.lat_deg), np.radians(o.lon_deg)
    x = np.asarray(north_m, dtype=float) / EARTH_RADIUS_M
    y = np.asarray(east_m, dtype=float) / EARTH_RADIUS_M
    c = np.hypot(x, y)
    small = c < _EPS
    cs = np.where(small, 1.0, c)
    sin_c, cos_c = np.sin(c), np.cos(c)
    lat = np.arcsin(np.clip(cos_c * np.sin(lat0) + x * sin_c * np.cos(lat0) / cs, -1.0, 1.0))
    lon = lon0 + np.arctan2(y * sin_c, cs * np.cos(lat0) * cos_c - x * np.sin(lat0) * sin_c)
    lat = np.where(small, lat0, lat)
    lon = np.where(small, lon0, lon)
    lon = (lon + np.pi) % (2.0 * np.pi) - np.pi
    return np.degrees(lat), np.degrees(lon)


def geodetic_to_neu(
    lat_deg: np.ndarray | float,
    lon_deg: np.ndarray | float,
    alt_m: np.ndarray | float,
    origin: OriginLike,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(north_m, east_m, up_m) of geodetic points relative to `origin`."""
    o = as_origin(origin)
    north, east = latlon_to_ne(lat_deg, lon_deg, o)
    return north, east, np.asarray(alt_m, dtype=float) - o.alt_m


def neu_to_geodetic(
    north_m: np.ndarray | float,
    east_m: np.ndarray | float,
    up_m: np.ndarray | float,
    origin: OriginLike,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lat_deg, lon_deg, alt_m AMSL) of local points `north_m`, `east_m`, `up_m`."""
    o = as_origin(origin)
    lat, lon = ne_to_latlon(north_m, east_m, o)
    return lat, lon, np.asarray(up_m, dtype=float) + o.alt_m


def mission_origin(lat_deg: float, lon_deg: float, alt_m: float) -> Origin:
    """The geodetic origin of the mission frame."""
    return Origin(float(lat_deg), float(lon_deg), float(alt_m))


def geodetic_to_xy(lat_deg: np.ndarray | float, lon_deg: np.ndarray | float,
                   origin: Origin) -> np.ndarray:
    """Mission-frame positions (..., 2) [x east, y north] of lat/lon arrays (deg)."""
    north, east = latlon_to_ne(lat_deg, lon_deg, origin)
    return np.stack([east, north], axis=-1)


def xy_to_geodetic(xy_m: np.ndarray, origin: Origin) -> tuple[np.ndarray, np.ndarray]:
    """(lat_deg, lon_deg) of mission-frame positions (..., 2) [x east, y north]."""
    xy = np.asarray(xy_m, dtype=float)
    return ne_to_latlon(xy[..., 1], xy[..., 0], origin)


def horizontal_distance_m(lat_a: float, lon_a: float, lat_b: float, lon_b: float) -> float:
    """Short horizontal distance (m) between two geodetic points, for arrival tests.

    Plain-float local flat-earth form on the same sphere (it runs on every position message,
    where numpy's per-call overhead would dominate); for the few metres of an arrival test it
    agrees with the azimuthal equidistant projection to well under 1 mm.
    """
    k = math.pi / 180.0 * EARTH_RADIUS_M
    dn = (lat_a - lat_b) * k
    de = (lon_a - lon_b) * k * math.cos(math.radians(0.5 * (lat_a + lat_b)))
    return math.hypot(dn, de)
