"""Shared per-vehicle arrays of a fleet: kinematics, status words, homes, stream schedule.

Vehicle i owns row i. The protocol state machines (`vehicle.Vehicle`) write their status into
these arrays, and the stream builders (`streams`) read them vectorised, so publishing telemetry
for a thousand vehicles costs a few numpy operations per tick instead of a Python call each.
Frames: `Bodies.pos_m` is north/east/up from the fleet origin; each vehicle's local NED frame
(LOCAL_POSITION_NED, SET_POSITION_TARGET_LOCAL_NED) has its origin at `local_origin_m[i]`, the
place it booted, as PX4's EKF origin; HOME_POSITION (`home_m[i]`) is reset at every arming.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mavswarm.core.plume import Plume
from mavswarm.geodesy import Origin
from sim_backend import px4
from sim_backend.kinematics import Bodies


@dataclass
class FleetArrays:
    """Everything the vectorised streams need, one row per vehicle."""

    origin: Origin
    bodies: Bodies
    sysid: np.ndarray  # (N,) uint8
    spill_ne_m: np.ndarray  # (2,)
    plume: Plume
    sigma_m: float
    sensor_rngs: list[np.random.Generator]
    gps_rngs: list[np.random.Generator]
    gps_noise_m: float = 0.0
    stream_ids: tuple[int, ...] = ()
    default_interval_s: np.ndarray = field(default=None)  # (S,) inf = off
    spread_phases: bool = True  # stagger streams over ticks (real time); False: all at once
    n: int = field(init=False)

    def __post_init__(self) -> None:
        n = self.n = self.bodies.count
        main, sub = px4.HOLD
        self.custom_mode = np.full(n, px4.custom_mode(main, sub), dtype=np.uint32)
        self.base_mode = np.full(n, px4.FLAG_CUSTOM, dtype=np.uint8)
        self.system_status = np.full(n, px4.MAV_STATE_STANDBY, dtype=np.uint8)
        self.landed_override = np.zeros(n, dtype=np.uint8)  # 0 = derive from height
        self.landed_state = np.full(n, px4.LANDED_ON_GROUND, dtype=np.uint8)
        self.local_origin_m = self.bodies.pos_m.copy()
        self.home_m = self.bodies.pos_m.copy()
        self.gps_err_m = np.zeros((n, 3))
        self.flight_s = np.zeros(n)
        self.sensor_ok = np.ones(n, dtype=bool)
        self.sp_type_mask = np.full(n, 0x9F8, dtype=np.uint16)
        s = len(self.stream_ids)
        if self.default_interval_s is None:
            self.default_interval_s = np.full(s, np.inf)
        self.interval_s = np.tile(np.asarray(self.default_interval_s, dtype=float), (n, 1))
        # a deterministic phase per vehicle spreads the load over the ticks; in lockstep,
        # encoding all vehicles of a stream in the same tick is cheaper (fewer, larger batches)
        phase = (np.arange(n) * 0.6180339887) % 1.0 if self.spread_phases else np.zeros(n)
        finite = np.isfinite(self.interval_s)
        self.next_due_s = np.where(finite, phase[:, None] * np.where(finite, self.interval_s, 0),
                                   np.inf)
        self.stream_col = {mid: k for k, mid in enumerate(self.stream_ids)}

    def update_landed(self) -> None:
        """Derive EXTENDED_SYS_STATE landed states (vectorised) from override, arming, height."""
        h = self.bodies.pos_m[:, 2] - self.bodies.ground_m
        derived = np.where(h > 0.3, px4.LANDED_IN_AIR, px4.LANDED_ON_GROUND)
        armed = self.bodies.armed
        ls = np.where(armed & (self.landed_override > 0), self.landed_override, derived)
        self.landed_state[:] = ls

    def set_interval(self, i: int, msg_id: int, interval_s: float, now_s: float) -> bool:
        """Set vehicle i's interval for stream `msg_id` (inf = off); False if not streamable."""
        col = self.stream_col.get(msg_id)
        if col is None:
            return False
        self.interval_s[i, col] = interval_s
        self.next_due_s[i, col] = now_s if np.isfinite(interval_s) else np.inf
        return True
