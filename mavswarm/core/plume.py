"""The chemical plume: concentration at a distance from the spill, and its inverse.

Model: steady-state isotropic diffusion from a continuous point source in an unbounded
medium, C(d) = Q / (4 pi D d), with Q the source strength (g/s) and D the diffusivity
(m^2/s). Distances are horizontal (the spill is treated as a vertical column, so a
vehicle's altitude layer does not bias the reading). Below `floor_m` the concentration is
capped at C(floor_m) so the model stays finite at the source.

The sensor noise that reproduces the paper exactly lives in distance space: a vehicle draws
e ~ N(0, sigma^2), forms d + e, and reports C(max(d + e, floor_m)); inverting that reading
gives back d_hat = d + e (to float32 precision of the MAVLink field) whenever d + e >= floor_m.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Plume:
    """Plume parameters: strength `q_g_s` (g/s), diffusivity `d_m2_s` (m^2/s), `floor_m` (m)."""

    q_g_s: float = 1000.0
    d_m2_s: float = 1.0
    floor_m: float = 0.01

    def __post_init__(self) -> None:
        for name, hi in (("q_g_s", 1e9), ("d_m2_s", 1e6), ("floor_m", 1e3)):
            value = getattr(self, name)
            if not (np.isfinite(value) and 0 < value <= hi):
                raise ValueError(f"plume.{name} must be in (0, {hi:g}], got {value!r}")


def concentration(distance_m: np.ndarray | float, plume: Plume) -> np.ndarray:
    """Concentration (g/m^3) at horizontal distance `distance_m` (any shape) from the source."""
    d = np.maximum(np.asarray(distance_m, dtype=float), plume.floor_m)
    return plume.q_g_s / (4.0 * np.pi * plume.d_m2_s * d)


def distance_from_concentration(conc_g_m3: np.ndarray | float, plume: Plume) -> np.ndarray:
    """Invert `concentration`: the distance (m) at which the plume has `conc_g_m3`.

    Non-positive or non-finite readings map to +inf (no information: farther than anything).
    """
    c = np.asarray(conc_g_m3, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        d = plume.q_g_s / (4.0 * np.pi * plume.d_m2_s * c)
    return np.where(np.isfinite(c) & (c > 0), d, np.inf)
