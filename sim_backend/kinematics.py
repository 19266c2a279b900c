"""Vectorised kinematic point mass for every vehicle of a fleet: one numpy step per tick.

Frame: north, east, up metres from the fleet's mission origin (see `mavswarm.geodesy`), with
flat ground at up = `ground_m`. Each vehicle either tracks a position target (moving straight
toward it at most `h_speed_m_s` horizontally and `up_speed_m_s` / `down_speed_m_s`
vertically, stopping exactly on it) or follows a velocity command (clipped to the same limits).
A disarmed vehicle is not controlled: it falls at `FALL_SPEED_M_S` to the ground and stays.
Shapes: N vehicles; positions and velocities (N, 3).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

FALL_SPEED_M_S = 8.0


@dataclass
class Bodies:
    """Kinematic state of N vehicles (arrays are mutated in place by `step`)."""

    pos_m: np.ndarray  # (N, 3) north, east, up
    vel_m_s: np.ndarray = field(default=None)  # (N, 3)
    target_m: np.ndarray = field(default=None)  # (N, 3) position target
    vel_cmd_m_s: np.ndarray = field(default=None)  # (N, 3) velocity command (north, east, up)
    use_vel: np.ndarray = field(default=None)  # (N,) bool: follow vel_cmd instead of target
    armed: np.ndarray = field(default=None)  # (N,) bool
    h_speed_m_s: np.ndarray = field(default=None)  # (N,)
    up_speed_m_s: np.ndarray = field(default=None)  # (N,)
    down_speed_m_s: np.ndarray = field(default=None)  # (N,)
    ground_m: np.ndarray = field(default=None)  # (N,)
    yaw_rad: np.ndarray = field(default=None)  # (N,)

    def __post_init__(self) -> None:
        self.pos_m = np.array(self.pos_m, dtype=float).reshape(-1, 3)
        n = self.pos_m.shape[0]
        defaults = {
            "vel_m_s": np.zeros((n, 3)),
            "target_m": self.pos_m.copy(),
            "vel_cmd_m_s": np.zeros((n, 3)),
            "use_vel": np.zeros(n, dtype=bool),
            "armed": np.zeros(n, dtype=bool),
            "h_speed_m_s": np.full(n, 5.0),
            "up_speed_m_s": np.full(n, 3.0),
            "down_speed_m_s": np.full(n, 1.5),
            "ground_m": self.pos_m[:, 2].copy(),
            "yaw_rad": np.zeros(n),
        }
        for name, value in defaults.items():
            if getattr(self, name) is None:
                setattr(self, name, value)

    @property
    def count(self) -> int:
        """Number of vehicles N."""
        return int(self.pos_m.shape[0])


def _limit_horizontal(d: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """Scale the horizontal part of displacements d (N, 3) to at most `limit` (N,) metres."""
    dist = np.hypot(d[:, 0], d[:, 1])
    scale = np.where(dist > limit, limit / np.maximum(dist, 1e-12), 1.0)
    d[:, 0] *= scale
    d[:, 1] *= scale
    return d


def step(b: Bodies, dt_s: float) -> None:
    """Advance all vehicles by `dt_s` seconds (in place): positions, velocities."""
    if b.count == 0:
        return
    want = b.target_m - b.pos_m
    vel_mode = b.use_vel & b.armed
    if vel_mode.any():
        want[vel_mode] = b.vel_cmd_m_s[vel_mode] * dt_s
    free = ~b.armed
    if free.any():
        want[free, 0:2] = 0.0
        want[free, 2] = b.ground_m[free] - b.pos_m[free, 2]
    d = _limit_horizontal(want, b.h_speed_m_s * dt_s)
    down = np.where(free, FALL_SPEED_M_S, b.down_speed_m_s)
    d[:, 2] = np.clip(d[:, 2], -down * dt_s, b.up_speed_m_s * dt_s)
    new = b.pos_m + d
    below = new[:, 2] < b.ground_m
    if below.any():
        new[below, 2] = b.ground_m[below]
    b.vel_m_s[:] = (new - b.pos_m) / dt_s
    b.pos_m[:] = new


def height_m(b: Bodies) -> np.ndarray:
    """Height above ground (N,) metres."""
    return b.pos_m[:, 2] - b.ground_m
