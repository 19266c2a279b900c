"""The fleet without sockets: vehicles, codecs, physics and stream schedule, stepped by ticks.

`Engine.receive(i, datagram, loss_now_s)` feeds one datagram to vehicle i and returns its
reply datagrams; `Engine.tick(loss_now_s, wall_now_s)` advances simulated time by one physics
step (vehicle timers, kinematics, telemetry due) and returns `(i, datagram)` pairs to send.
The socket layer (`fleet.Fleet`) only moves bytes, applies faults and keeps time. Several
frames for one vehicle in one tick share a datagram (as PX4's UDP link does), up to ~1.4 kB.

Client-coupled lockstep (`advance`): simulated time jumps as far as the physics needs, in
macro steps of `JUMP_STEP_S` (the kinematics is exact over any step: straight lines at the
speed limits, stopping on the target), until no vehicle is moving or timing a mode change
(take-off, landing, disarm) and, when asked, until every position and sensor stream fell due
once. Telemetry that falls due inside a jump is coalesced: each due stream is sent once, at
the end, with the final state. A 5 m move at 5 m/s is one second of simulated time, and a
few milliseconds of CPU.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np

from mavswarm.geodesy import Origin
from mavswarm.mavlink_codec import BatchEncoder, Codec
from sim_backend import px4, streams
from sim_backend.config import FleetConfig
from sim_backend.kinematics import Bodies, step
from sim_backend.state import FleetArrays
from sim_backend.vehicle import Vehicle

MAX_DATAGRAM = 1400
_POSITION_STREAMS = (24, 32, 33)
JUMP_STEP_S = 0.1  # macro step of a lockstep jump (vehicle mode checks run this often)
ROUND_STREAMS = (33, 251)  # a round's jump lasts until these fell due for every vehicle
_TIMED_MODES = tuple(px4.custom_mode(*m) for m in (px4.TAKEOFF, px4.LAND, px4.RTL))
_OFFBOARD = px4.custom_mode(*px4.OFFBOARD)
_HOLD = px4.custom_mode(*px4.HOLD)
_DUE_EPS_S = 1e-9  # streams due within this of a tick fall due at that tick


def build_arrays(cfg: FleetConfig) -> FleetArrays:
    """The fleet's shared arrays: homes laid out, per-vehicle seeded generators, stream rates."""
    homes = cfg.homes()
    n = cfg.count
    bodies = Bodies(np.c_[homes, np.zeros(n)])
    bodies.h_speed_m_s[:] = cfg.cruise_speed_m_s
    seqs = np.random.SeedSequence(cfg.seed).spawn(n)
    pairs = [s.spawn(2) for s in seqs]
    rates = cfg.rates_hz()
    ids = streams.STREAM_IDS
    interval = np.array([1.0 / rates[m] if rates[m] > 0 else math.inf for m in ids])
    return FleetArrays(
        origin=Origin(*cfg.origin), bodies=bodies,
        sysid=np.array(cfg.sysid_list(), dtype=np.uint8),
        spill_ne_m=np.asarray(cfg.spill_ne_m, dtype=float), plume=cfg.plume,
        sigma_m=float(cfg.sigma_m),
        sensor_rngs=[np.random.default_rng(p[0]) for p in pairs],
        gps_rngs=[np.random.default_rng(p[1]) for p in pairs],
        gps_noise_m=float(cfg.gps_noise_m), stream_ids=ids, default_interval_s=interval,
        spread_phases=not cfg.lockstep)


def _pack_datagrams(frames: list[bytes]) -> list[bytes]:
    out, cur, size = [], [], 0
    for f in frames:
        if cur and size + len(f) > MAX_DATAGRAM:
            out.append(b"".join(cur))
            cur, size = [], 0
        cur.append(f)
        size += len(f)
    if cur:
        out.append(b"".join(cur))
    return out


class Engine:
    """N vehicles stepped together; pure computation, no I/O."""

    def __init__(self, cfg: FleetConfig) -> None:
        self.cfg = cfg
        self.arrays = a = build_arrays(cfg)
        if cfg.autopilot == "ardupilot":
            from sim_backend.ardupilot import (
                CAPABILITIES,
                FLIGHT_SW_VERSION,
                TABLE,
                ArduCopterVehicle,
            )

            a.autopilot_id, a.capabilities, a.sw_version = (
                TABLE.mav_autopilot, CAPABILITIES, FLIGHT_SW_VERSION)
            params = {"WPNAV_SPEED": min(2000.0, 100.0 * float(cfg.cruise_speed_m_s))}
            self.vehicles = [ArduCopterVehicle(i, a, params, cfg.ready_delay_s)
                             for i in range(a.n)]
        else:
            params = {"MPC_XY_CRUISE": float(cfg.cruise_speed_m_s),
                      "NAV_DLL_ACT": float(cfg.datalink_loss_action)}
            self.vehicles = [Vehicle(i, a, params) for i in range(a.n)]
        self.links = [Codec(int(s), 1, cfg.signing_key) for s in a.sysid]
        self.stream_links: dict[int, Codec] = {}  # TCP clients' codecs (no datagram resets)
        self.encoders = {mid: BatchEncoder(cls) for mid, (cls, _) in streams.STREAMS.items()}
        self.seq = np.zeros(a.n, dtype=np.int64)
        self.wake_s = np.zeros(a.n)
        self.can_send = np.ones(a.n, dtype=bool)
        self.last_hb_wall = np.full(a.n, -math.inf)
        self.tx_messages = np.zeros(a.n, dtype=np.int64)
        self.tx_datagrams = np.zeros(a.n, dtype=np.int64)
        self.now_s = 0.0
        self.ticks = 0
        self.dt_s = 1.0 / cfg.physics_hz
        self.signed = cfg.signing_key is not None

    # ----- input -----------------------------------------------------------------------------
    def receive(self, i: int, data: bytes, loss_now_s: float | None = None,
                stream: bool = False) -> tuple[list, int]:
        """(reply datagrams, number of valid messages) for one datagram to vehicle i; with
        `stream`, bytes of vehicle i's TCP client (frames may span calls)."""
        if stream:
            link = self.stream_links.get(i)
            if link is None:
                link = self.stream_links[i] = Codec(int(self.arrays.sysid[i]), 1,
                                                    self.cfg.signing_key, stream=True)
            msgs = link.parse(data)
        else:
            msgs = self.links[i].parse(data)
        frames: list[bytes] = []
        v = self.vehicles[i]
        for m in msgs:
            try:
                replies = v.handle(m, self.now_s, loss_now_s)
            except Exception:  # a message must never take the fleet down: count it
                v.counts["handler_error"] += 1
                replies = []
            frames.extend(self._pack(i, r) for r in replies)
        self.wake_s[i] = v.wake_s
        return self._out(i, frames), len(msgs)

    def _pack(self, i: int, msg) -> bytes:
        frame = self.links[i].pack(msg, int(self.seq[i]))
        self.seq[i] += 1
        return frame

    def _out(self, i: int, frames: list[bytes]) -> list[bytes]:
        if not frames:
            return []
        self.tx_messages[i] += len(frames)
        grams = _pack_datagrams(frames)
        self.tx_datagrams[i] += len(grams)
        return grams

    # ----- time ------------------------------------------------------------------------------
    def tick(self, loss_now_s: float | None = None, wall_now_s: float | None = None) -> list:
        """Advance one physics step; returns [(i, datagram), ...] to send."""
        self.ticks += 1
        self.now_s = t = self.ticks * self.dt_s
        outbox: dict[int, list[bytes]] = {}
        self._tick_vehicles(np.flatnonzero(self.wake_s <= t), t, loss_now_s, outbox)
        a = self.arrays
        step(a.bodies, self.dt_s)
        a.update_landed()
        a.flight_s += self.dt_s * a.bodies.armed
        self._streams(t, wall_now_s, outbox)
        return self._flush(outbox)

    # ----- client-coupled lockstep ----------------------------------------------------------
    def busy(self) -> np.ndarray:
        """(N,) vehicles that need simulated time: moving, off their target while armed,
        falling, or in a timed mode (take-off, landing, RTL)."""
        a = self.arrays
        b = a.bodies
        armed = b.armed
        off = (np.abs(b.target_m - b.pos_m) > 1e-6).any(axis=1)
        moving = (np.abs(b.vel_m_s) > 1e-9).any(axis=1)
        steering = b.use_vel & (np.abs(b.vel_cmd_m_s) > 1e-9).any(axis=1)
        falling = ~armed & (b.pos_m[:, 2] - b.ground_m > 1e-6)
        cm = a.custom_mode
        timed = (cm == _TIMED_MODES[0]) | (cm == _TIMED_MODES[1]) | (cm == _TIMED_MODES[2])
        return (armed & (off | steering | timed)) | falling | moving

    def round_until_s(self) -> float:
        """Sim time by which every sending vehicle's position and sensor streams fell due after
        now (at least one physics step on: a round's reports must be newer than its start)."""
        a = self.arrays
        cols = [a.stream_col[m] for m in ROUND_STREAMS]
        due = a.next_due_s[:, cols][self.can_send]
        due = due[np.isfinite(due)]
        soonest = self.now_s + self.dt_s
        return max(float(due.max()), soonest) if due.size else soonest

    def advance(self, loss_now_s: float, wall_now_s: float, until_s: float | None = None,
                max_s: float = 5.0, emit: np.ndarray | None = None) -> list:
        """One lockstep jump (see module docstring): at least to `until_s`, then while anything
        is busy, at most `max_s`; returns [(i, datagram), ...] to send. With `emit` (N,) only
        those vehicles' due streams go out (the others stay due for a later jump); events
        (acks, mode changes) go out for all."""
        start = self.now_s
        until = start if until_s is None else min(until_s, start + max_s)
        k = max(1, int(round(JUMP_STEP_S / self.dt_s)))
        outbox: dict[int, list[bytes]] = {}
        a = self.arrays
        landed0, armed0 = a.landed_state.copy(), a.bodies.armed.copy()
        while True:
            t_left = until - self.now_s
            if t_left <= 1e-9 and not self.busy().any():
                break
            if self.now_s - start >= max_s - 1e-9:
                break
            steps = self._jump_steps(k, t_left, start + max_s - self.now_s)
            self.ticks += steps
            self.now_s = t = self.ticks * self.dt_s
            # offboard vehicles only check their setpoint stream on the loss (wall) clock,
            # which a jump does not move: they are checked once, at the end
            woken = (self.wake_s <= t) & (a.custom_mode != _OFFBOARD)
            self._tick_vehicles(np.flatnonzero(woken), t, loss_now_s, outbox)
            step(a.bodies, steps * self.dt_s)
            a.update_landed()
            a.flight_s += steps * self.dt_s * a.bodies.armed
        t = self.now_s
        b = a.bodies
        # a vehicle that stopped on its position target is at rest, whatever speed its last
        # macro step averaged (else every round would cost one more jump, and its telemetry)
        rest = b.armed & ~b.use_vel & (np.abs(b.target_m - b.pos_m) <= 1e-6).all(axis=1)
        b.vel_m_s[rest] = 0.0
        # a touchdown or an auto-disarm inside the jump is told at once (time may stand still
        # after it): EXTENDED_SYS_STATE and HEARTBEAT fall due now for those vehicles
        for mid, changed in ((245, a.landed_state != landed0), (0, b.armed != armed0)):
            col = a.stream_col.get(mid)
            if col is not None and changed.any():
                rows = changed & np.isfinite(a.interval_s[:, col])
                a.next_due_s[rows, col] = np.minimum(a.next_due_s[rows, col], t)
        self._tick_vehicles(np.flatnonzero(self.wake_s <= t), t, loss_now_s, outbox)
        self._streams(t, wall_now_s, outbox, emit)
        return self._flush(outbox)

    def _jump_steps(self, k: int, t_left: float, room_s: float) -> int:
        """Physics steps of the next macro step: straight to where every vehicle rests when
        all fly position targets (the kinematics is exact over any step), else `k`."""
        a = self.arrays
        b = a.bodies
        cm = a.custom_mode
        timed = (cm == _TIMED_MODES[0]) | (cm == _TIMED_MODES[1]) | (cm == _TIMED_MODES[2])
        falling = ~b.armed & (b.pos_m[:, 2] - b.ground_m > 1e-6)
        need = math.ceil(max(t_left, 0.0) / self.dt_s - 1e-9)
        if ((b.use_vel & b.armed) | falling).any():
            rest = k
        elif timed.any():
            rest = self._event_steps(k, timed)
        else:
            d = (b.target_m - b.pos_m)[b.armed]
            h = np.hypot(d[:, 0], d[:, 1]) / b.h_speed_m_s[b.armed]
            v = np.where(d[:, 2] > 0, d[:, 2] / b.up_speed_m_s[b.armed],
                         -d[:, 2] / b.down_speed_m_s[b.armed])
            t_rest = float(np.maximum(h, v).max()) if d.size else 0.0
            rest = math.ceil(t_rest / self.dt_s - 1e-9)
        room = max(1, math.floor(room_s / self.dt_s + 1e-9))
        return max(1, min(room, max(rest, need) if rest > 0 else max(need, 1)))

    def _event_steps(self, k: int, timed: np.ndarray) -> int:
        """Steps to the next mode event while vehicles take off or land (PX4 TAKEOFF / LAND,
        everyone else in HOLD or OFFBOARD): the take-off altitude reached, a touchdown, a
        disarm after touchdown, a vehicle timer; the straight-line kinematics is exact in
        between, so a 100 m descent is a few dozen steps, not a thousand. Anything else
        (RTL's phases, other modes) steps `k`."""
        a, b, t = self.arrays, self.arrays.bodies, self.now_s
        cm = a.custom_mode
        takeoff, land = cm == _TIMED_MODES[0], cm == _TIMED_MODES[1]
        calm = takeoff | land | (cm == _OFFBOARD) | (cm == _HOLD)
        if (timed & ~(takeoff | land)).any() or (b.armed & ~calm).any():
            return k
        events = [np.inf]
        dz = np.abs(b.target_m[takeoff, 2] - b.pos_m[takeoff, 2])  # HOLD below 0.05 m
        events += ((dz - 0.04) / b.up_speed_m_s[takeoff]).tolist()
        h = b.pos_m[:, 2] - b.ground_m
        air = land & (h >= 0.05)
        events += ((h[air] - 0.04) / b.down_speed_m_s[air]).tolist()
        for i in np.flatnonzero(land & (h < 0.05)).tolist():  # down: disarm after the delay
            v = self.vehicles[i]
            if v.touchdown_s < math.inf:
                events.append(v.touchdown_s + max(v.params["COM_DISARM_LAND"], 0.0) - t)
        sleeping = (cm != _OFFBOARD) & np.isfinite(self.wake_s) & (self.wake_s > t)
        events += (self.wake_s[sleeping] - t).tolist()
        first = min(events)
        if not math.isfinite(first) or first <= self.dt_s:
            return k
        return max(k, math.ceil(first / self.dt_s - 1e-9))

    def keepalive(self, wall_now_s: float, period_s: float = 1.0) -> list:
        """Heartbeats of vehicles silent for `period_s` wall seconds, without advancing time
        (a coupled fleet between rounds)."""
        a = self.arrays
        late = (wall_now_s - self.last_hb_wall) >= period_s
        rows = np.flatnonzero(late & np.isfinite(a.interval_s[:, 0]) & self.can_send)
        if rows.size == 0:
            return []
        self.last_hb_wall[rows] = wall_now_s
        return [(i, f) for i, f in zip(rows.tolist(), self._encode(0, rows, self.now_s),
                                       strict=True)]

    def heartbeat(self, i: int) -> bytes:
        """One HEARTBEAT of vehicle i now (a coupled fleet announces mode changes at once)."""
        return self._pack(i, streams.one_message(self.arrays, 0, i, self.now_s))

    def _tick_vehicles(self, rows: np.ndarray, t: float, loss_now_s: float | None,
                       outbox: dict) -> None:
        for i in rows.tolist():
            v = self.vehicles[i]
            try:
                msgs = v.tick(t, loss_now_s)
            except Exception:  # a bug in one vehicle must not stop the fleet: count it
                v.counts["handler_error"] += 1
                v.wake_s, msgs = math.inf, []
            self.wake_s[i] = v.wake_s
            if msgs:
                outbox.setdefault(i, []).extend(self._pack(i, m) for m in msgs)

    def _flush(self, outbox: dict) -> list:
        sent = []
        for i, frames in outbox.items():
            if self.can_send[i]:
                sent.extend((i, g) for g in self._out(i, frames))
        return sent

    def _due(self, t: float, wall_now_s: float | None,
             emit: np.ndarray | None = None) -> np.ndarray:
        a = self.arrays
        # with a tolerance: a due time summed from intervals (92.32 + 0.2) can sit a rounding
        # error past the tick time that a jump stops at (`round_until_s`), which then left
        # that stream undue and the round's report unsent until the server asked again
        due = a.next_due_s <= t + _DUE_EPS_S
        if wall_now_s is not None:  # keepalive: a heartbeat at least every wall second
            late = (wall_now_s - self.last_hb_wall) >= 1.25
            due[:, 0] |= late & np.isfinite(a.interval_s[:, 0])
        due &= (self.can_send if emit is None else self.can_send & emit)[:, None]
        return due

    def _streams(self, t: float, wall_now_s: float | None, outbox: dict,
                 emit: np.ndarray | None = None) -> None:
        a = self.arrays
        due = self._due(t, wall_now_s, emit)
        cols = np.flatnonzero(due.any(axis=0))
        if cols.size == 0:
            return
        if a.gps_noise_m > 0:
            self._gps_noise(np.flatnonzero(due[:, [a.stream_col[m] for m in _POSITION_STREAMS]]
                                           .any(axis=1)))
        for col in cols.tolist():
            rows = np.flatnonzero(due[:, col])
            iv = a.interval_s[rows, col]
            nxt = a.next_due_s[rows, col] + iv
            a.next_due_s[rows, col] = np.where(nxt <= t, t + iv, nxt)
            mid = a.stream_ids[col]
            if mid == 0 and wall_now_s is not None:
                self.last_hb_wall[rows] = wall_now_s
            rows = streams.eligible(a, mid, rows)
            if rows.size:
                for i, f in zip(rows.tolist(), self._encode(mid, rows, t), strict=True):
                    outbox.setdefault(i, []).append(f)

    def _encode(self, mid: int, rows: np.ndarray, t: float) -> list[bytes]:
        a = self.arrays
        if self.signed:
            return [self._pack(i, streams.one_message(a, mid, i, t)) for i in rows.tolist()]
        _, build = streams.STREAMS[mid]
        frames = self.encoders[mid].encode(build(a, rows, t), a.sysid[rows], self.seq[rows] & 0xFF)
        self.seq[rows] += 1
        return frames

    def _gps_noise(self, rows: np.ndarray) -> None:
        a = self.arrays
        for i in rows.tolist():
            a.gps_err_m[i] = a.gps_rngs[i].normal(0.0, a.gps_noise_m, 3)

    # ----- inspection ------------------------------------------------------------------------
    def counters(self, i: int) -> dict[str, int]:
        """Wire, protocol and transmit counters of vehicle i."""
        c: Counter = Counter()
        c.update(self.links[i].counts)
        c.update(self.vehicles[i].counts)
        c["tx_messages"] = int(self.tx_messages[i])
        c["tx_datagrams"] = int(self.tx_datagrams[i])
        return dict(c)
