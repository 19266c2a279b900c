"""A fleet of emulated PX4 vehicles on one asyncio loop in a background thread, one UDP socket each.

    from sim_backend.fleet import Fleet, FleetConfig
    with Fleet(FleetConfig(count=3, listen_ports=[0] * 3, send_ports=[None] * 3)) as fleet:
        host, port = fleet.endpoint(0)    # what a client sends to

Time: simulated time advances in physics steps of 1/physics_hz; at `speed_factor` F it runs F
times faster than the wall clock (falling behind gracefully when the CPU is short), with
`lockstep=True` as fast as the CPU allows. With `coupled=True` too (the client-coupled
lockstep of the twin server's embedded fleet) simulated time stands still until something
needs it: for one round, when the client calls `advance_round()` after sending its setpoints
(or sends `ADVANCE` to `control_endpoint()` from `host:control_port`), it jumps as far as the
physics needs (`Engine.advance`: until every vehicle arrived and its position and sensor
streams fell due once); between rounds, while a vehicle climbs or lands, it runs at up to
FREE_SPEED times the wall clock. Telemetry inside a jump is coalesced, a HEARTBEAT announces
each mode or arming change at once, and heartbeats keep going every KEEPALIVE_S while time
stands still. Loss timeouts (COM_OF_LOSS_T, COM_DL_LOSS_T) run on wall-clock time, as PX4's rcS
scales them by the speed factor: sim time / F in real-time mode, the wall clock in lockstep.
A heartbeat also goes out at least once per wall second whatever the speed (MAVSDK times out
after 3 s without one), e.g. in lockstep with a large slow fleet.

Destinations: with a send port (PX4 layout) a vehicle sends there until the first valid MAVLink
message arrives, then locks onto that sender for good, as a PX4 UDP link does; in udpin mode
(send port None) it answers whoever sent last. With a signing key only a correctly signed
frame can set or move a destination (an unsigned HEARTBEAT is read, but moves nothing). With
`peer_only` a vehicle talks to its send port's address alone and drops every datagram from
anywhere else (counted `rx_foreign_address`): the twin server's embedded fleet.

Faults (thread-safe, any time): `kill(i)` silences vehicle i (no tx, rx dropped; it keeps being
simulated) until `revive(i)`; `cut_link(i, s)` silences it for s simulated seconds;
`drop_fraction(i, p)` drops each datagram in either direction with probability p;
`fail_sensor(i)` stops its CHEM readings. Dropped traffic is counted (`rx_dropped_fault`,
`tx_dropped_fault`).

TCP (`tcp_ports`, as ArduPilot SITL's SERIAL0): vehicle i also listens on a TCP port and
serves one client at a time (a second one is closed at once, counted `tcp_extra_client`);
everything the vehicle sends goes to its UDP destination, if any, and to the TCP client.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import math
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable

import numpy as np

from mavswarm.geodesy import neu_to_geodetic
from sim_backend import px4
from sim_backend.config import FleetConfig
from sim_backend.engine import Engine

__all__ = ["Fleet", "FleetConfig"]
_RX_BURST = 256
_MIN_SLEEP_S = 0.001
_TCP_QUEUE_MAX = 1 << 20  # bytes queued for a slow TCP client before frames are dropped
_OFFBOARD = px4.custom_mode(*px4.OFFBOARD)
ADVANCE = b"ADVANCE"  # the coupled lockstep's round request on the control socket
KEEPALIVE_S = 1.0  # coupled fleet, time standing still: heartbeats this often (wall), as PX4
KEEPALIVE_CHECK_S = 0.25  # ... looked at this often even while input keeps the loop busy
# coupled fleet, busy between rounds (climbing, landing): simulated time runs up to this many
# times the wall clock in chunks; each chunk's coalesced telemetry goes to the vehicles that
# were busy in it and to those silent for IDLE_TELEMETRY_S wall seconds (as many as the chunk's
# share of FREE_MSGS_S leaves, the longest silent first), and the chunks come about every
# max(FREE_CHUNK_S, reporting vehicles / FREE_MSGS_S) wall seconds (so a thousand
# landing vehicles do not flood the client, and fifty climbing ones are not held back by a
# thousand idle ones)
FREE_SPEED = 400.0
FREE_MSGS_S = 1000.0
FREE_CHUNK_S = 0.05
IDLE_TELEMETRY_S = 1.0
# ... and each chunk jumps at most this many vehicle-seconds of simulated time (at least 5 s):
# 20 s for 50 vehicles, 5 s from 200 on (a chunk's CPU grows with N x its length)
FREE_CHUNK_VEHICLE_S = 1000.0
REALTIME_CHUNK_S = 0.01  # real time x speed factor: the sockets are read at least this often


class Fleet:
    """N vehicles, their sockets and their clock (see module docstring)."""

    def __init__(self, cfg: FleetConfig) -> None:
        self.cfg = cfg
        self.engine = Engine(cfg)
        n = cfg.count
        self._socks: list[socket.socket] = []
        self._endpoints: list[tuple[str, int]] = []
        self._dest: list[tuple[str, int] | None] = [
            None if p is None else (cfg.host, p) for p in cfg.sends()]
        self._udpin = [p is None for p in cfg.sends()]
        self._locked = [False] * n  # PX4 layout: the first sender fixes the destination
        self._has_dest = np.array([d is not None for d in self._dest], dtype=bool)
        self._killed = np.zeros(n, dtype=bool)
        self._cut_until = np.full(n, -math.inf)
        self._drop_p = np.zeros(n)
        self._faults = [Counter() for _ in range(n)]
        self._rng = np.random.default_rng([cfg.seed, 0x44524F50])
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._stop: asyncio.Event | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._wall0 = 0.0
        self._closed = False
        self._tcp_listen: dict[int, socket.socket] = {}
        self._tcp_client: dict[int, socket.socket] = {}
        self._tcp_out: dict[int, bytearray] = {}
        self._tcp_endpoints: dict[int, tuple[str, int]] = {}
        self._control: socket.socket | None = None
        self.control_rejected = 0
        self._stall_s = 0.0
        self._last_keepalive = 0.0

    # ----- lifecycle -------------------------------------------------------------------------
    def start(self) -> Fleet:
        """Bind every socket and start the loop thread; returns once all sockets are bound."""
        if self._closed:
            raise RuntimeError("this fleet was stopped; create a new Fleet to start again")
        if self._thread is not None:
            return self
        try:
            for port in self.cfg.listen():
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self._socks.append(s)
                s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
                s.bind((self.cfg.bind_address(), port))
                s.setblocking(False)
                self._endpoints.append(s.getsockname()[:2])
            for i, port in enumerate(self.cfg.tcp_ports or []):
                t = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                self._tcp_listen[i] = t
                t.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                t.bind((self.cfg.bind_address(), port))
                t.listen(4)
                t.setblocking(False)
                self._tcp_endpoints[i] = t.getsockname()[:2]
            if self.cfg.coupled:
                self._control = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                self._control.bind((self.cfg.bind_address(), 0))
                self._control.setblocking(False)
        except OSError as exc:
            self._close_sockets()
            raise OSError(f"cannot bind vehicle socket on {self.cfg.bind_address()}: {exc}") \
                from exc
        self._thread = threading.Thread(target=self._run_thread, name="sim_backend-fleet",
                                        daemon=True)
        self._thread.start()
        self._ready.wait(10.0)
        if self._error is not None:
            self.stop()
            raise RuntimeError("fleet loop failed to start") from self._error
        return self

    def stop(self) -> None:
        """Stop the loop, join the thread and close all sockets (idempotent)."""
        if self._loop is not None and self._stop is not None and self._thread is not None:
            with contextlib.suppress(RuntimeError):  # loop already closed
                self._loop.call_soon_threadsafe(self._stop.set)
        if self._thread is not None:
            self._thread.join(10.0)
        self._close_sockets()
        self._closed = True

    def __enter__(self) -> Fleet:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _close_sockets(self) -> None:
        for s in [*self._socks, *self._tcp_listen.values(), *self._tcp_client.values()]:
            s.close()
        if self._control is not None:
            self._control.close()

    def _run_thread(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._main())
        except BaseException as exc:  # surfaced through start()
            self._error = exc
            self._ready.set()
        finally:
            loop.close()

    async def _main(self) -> None:
        loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        for i, s in enumerate(self._socks):
            loop.add_reader(s.fileno(), self._on_readable, i)
        for i, t in self._tcp_listen.items():
            loop.add_reader(t.fileno(), self._on_accept, i)
        if self._control is not None:
            loop.add_reader(self._control.fileno(), self._on_control)
        try:
            self._wall0 = time.monotonic()
            self._ready.set()
            if self.cfg.coupled:
                await self._run_coupled()
            elif self.cfg.lockstep:
                await self._run_lockstep()
            else:
                await self._run_realtime()
        finally:
            for s in [*self._socks, *self._tcp_listen.values()]:
                loop.remove_reader(s.fileno())
            for i in list(self._tcp_client):
                self._tcp_close(i)
            if self._control is not None:
                loop.remove_reader(self._control.fileno())

    # ----- clocks ----------------------------------------------------------------------------
    def _loss_now(self) -> float:
        if self.cfg.lockstep:  # a coupled fleet's own stalls (no CPU) are not the client's
            return time.monotonic() - self._wall0 - self._stall_s
        return self.engine.now_s / self.cfg.speed_factor

    async def _run_realtime(self) -> None:
        eng, f = self.engine, self.cfg.speed_factor
        wall0, sim0 = time.monotonic(), eng.now_s
        max_batch = max(1, int(0.5 * f / eng.dt_s))  # at most 0.5 s wall of catch-up
        # ticks between two reads of the sockets: catching up must not leave the client's
        # setpoints unread for seconds of simulated time (a CPU-short fleet at 20x did)
        chunk = max(1, int(REALTIME_CHUNK_S * f / eng.dt_s))
        while not self._stop.is_set():
            target = sim0 + (time.monotonic() - wall0) * f
            todo = int((target - eng.now_s) / eng.dt_s)
            if todo > max_batch:  # CPU short: slow down instead of spiralling
                wall0, sim0 = time.monotonic(), eng.now_s
                todo = max_batch
            todo = min(todo, chunk)
            for _ in range(todo):
                self._tick(time.monotonic() - self._wall0)
            wait = wall0 + (eng.now_s + eng.dt_s - sim0) / f - time.monotonic()
            await asyncio.sleep(max(wait, _MIN_SLEEP_S if todo == 0 else 0.0))

    async def _run_lockstep(self) -> None:
        while not self._stop.is_set():
            self._tick(time.monotonic() - self._wall0)
            await asyncio.sleep(0)

    async def _run_coupled(self) -> None:
        eng = self.engine
        self._jump(eng.round_until_s())  # publish the initial state once
        told = np.full(self.cfg.count, time.monotonic())  # last busy-chunk telemetry (wall)
        emit_s = 0.05
        last = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            if now - last > 0.5 + emit_s:  # this process got no CPU for a while
                self._stall_s += now - last
            last = now
            # an OFFBOARD vehicle moves in the rounds' jumps only: setpoints read as they
            # arrive, before their round's ADVANCE, must not start a paced chunk of their own
            # (that flew part of the fleet early and sent its telemetry twice per round)
            busy = eng.busy() & (eng.arrays.custom_mode != _OFFBOARD)
            if busy.any():  # climbing or landing: paced, coalesced, at most 5 s of sim per chunk
                emit = busy.copy()
                idle = np.flatnonzero(~busy & (now - told >= IDLE_TELEMETRY_S))
                if idle.size:  # the longest silent first, a chunk's share of FREE_MSGS_S
                    share = max(1, int(FREE_MSGS_S * FREE_CHUNK_S) - int(busy.sum()))
                    emit[idle[np.argsort(told[idle], kind="stable")[:share]]] = True
                told[emit] = now
                emit_s = max(FREE_CHUNK_S, int(emit.sum()) / FREE_MSGS_S)
                chunk_s = max(5.0, FREE_CHUNK_VEHICLE_S / self.cfg.count)
                self._jump(None, max_s=min(FREE_SPEED * emit_s, chunk_s), emit=emit)
            else:
                emit_s = 0.005
            self._keepalive()
            await asyncio.sleep(emit_s)

    def _keepalive(self) -> None:
        """Coupled fleet: the heartbeats of vehicles silent for KEEPALIVE_S (wall)."""
        self._last_keepalive = now = time.monotonic()
        self.engine.can_send = self._sendable()
        for i, gram in self.engine.keepalive(now - self._wall0, KEEPALIVE_S):
            self._send(i, gram)

    def _jump(self, until_s: float | None, max_s: float = 5.0,
              emit: np.ndarray | None = None) -> float:
        eng = self.engine
        eng.can_send = self._sendable()
        for i, gram in eng.advance(self._loss_now(), time.monotonic() - self._wall0, until_s,
                                   max_s, emit):
            self._send(i, gram)
        return eng.now_s

    def advance_round(self) -> float:
        """Coupled lockstep: read what the client sent (its setpoints), then jump until every
        vehicle arrived and reported its position and reading once; returns the sim time."""
        return self._call(self._round)

    def _round(self) -> float:
        for i in range(self.cfg.count):
            self._on_readable(i)
        return self._jump(self.engine.round_until_s())

    def control_endpoint(self) -> tuple[str, int] | None:
        """(host, port) of the coupled fleet's control socket (ADVANCE requests)."""
        return None if self._control is None else self._control.getsockname()[:2]

    def _on_control(self) -> None:
        """ADVANCE from the client's control port: one round's jump (anything else is
        counted and ignored)."""
        want = (self.cfg.host, self.cfg.control_port)
        for _ in range(_RX_BURST):
            try:
                data, addr = self._control.recvfrom(64)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            if data == ADVANCE and (self.cfg.control_port is None or addr == want):
                self._round()
            else:
                self.control_rejected += 1

    @property
    def coupled(self) -> bool:
        """True for the client-coupled lockstep."""
        return self.cfg.coupled

    def _tick(self, wall_now: float | None) -> None:
        eng = self.engine
        eng.can_send = self._sendable()
        for i, gram in eng.tick(self._loss_now(), wall_now):
            self._send(i, gram)

    def _sendable(self) -> np.ndarray:
        return ~self._killed & (self.engine.now_s >= self._cut_until) & self._has_dest

    # ----- I/O -------------------------------------------------------------------------------
    def _silenced(self, i: int) -> bool:
        return bool(self._killed[i] or self.engine.now_s < self._cut_until[i])

    def _dropped(self, i: int) -> bool:
        p = self._drop_p[i]
        return p > 0 and self._rng.random() < p

    def _send(self, i: int, gram: bytes) -> None:
        dest = self._dest[i]
        if (dest is None and i not in self._tcp_client) or self._silenced(i):
            return
        if self._dropped(i):
            self._faults[i]["tx_dropped_fault"] += 1
            return
        if i in self._tcp_client:
            self._tcp_send(i, gram)
        if dest is None:
            return
        try:
            self._socks[i].sendto(gram, dest)
        except OSError:
            self._faults[i]["tx_errors"] += 1

    # ----- TCP (one client per vehicle) ------------------------------------------------------
    def _on_accept(self, i: int) -> None:
        try:
            conn, _ = self._tcp_listen[i].accept()
        except (BlockingIOError, InterruptedError, OSError):
            return
        if i in self._tcp_client:
            self._faults[i]["tcp_extra_client"] += 1
            conn.close()
            return
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._tcp_client[i] = conn
        self._tcp_out[i] = bytearray()
        self._has_dest[i] = True
        self._faults[i]["tcp_clients"] += 1
        asyncio.get_running_loop().add_reader(conn.fileno(), self._on_tcp, i)

    def _on_tcp(self, i: int) -> None:
        conn = self._tcp_client.get(i)
        if conn is None:
            return
        try:
            data = conn.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:
            self._tcp_close(i)
            return
        if self._silenced(i) or self._dropped(i):
            self._faults[i]["rx_dropped_fault"] += 1
            return
        replies, _ = self.engine.receive(i, data, self._loss_now(), stream=True)
        for gram in replies:
            self._send(i, gram)

    def _tcp_send(self, i: int, data: bytes) -> None:
        out = self._tcp_out[i]
        if out:  # earlier bytes still queued: keep the stream in order
            if len(out) + len(data) > _TCP_QUEUE_MAX:
                self._faults[i]["tx_tcp_full"] += 1
                return
            out += data
            return
        try:
            sent = self._tcp_client[i].send(data)
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError:
            self._tcp_close(i)
            return
        if sent < len(data):
            out += data[sent:]
            asyncio.get_running_loop().add_writer(self._tcp_client[i].fileno(),
                                                  self._tcp_flush, i)

    def _tcp_flush(self, i: int) -> None:
        conn, out = self._tcp_client.get(i), self._tcp_out.get(i)
        if conn is None or out is None:
            return
        try:
            sent = conn.send(out)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._tcp_close(i)
            return
        del out[:sent]
        if not out:
            asyncio.get_running_loop().remove_writer(conn.fileno())

    def _tcp_close(self, i: int) -> None:
        conn = self._tcp_client.pop(i, None)
        self._tcp_out.pop(i, None)
        if conn is None:
            return
        loop = asyncio.get_running_loop()
        with contextlib.suppress(Exception):
            loop.remove_reader(conn.fileno())
            loop.remove_writer(conn.fileno())
        conn.close()
        self._has_dest[i] = self._dest[i] is not None

    def _on_readable(self, i: int) -> None:
        if self.cfg.coupled and time.monotonic() - self._last_keepalive > KEEPALIVE_CHECK_S:
            self._keepalive()  # a flood of input must not silence the heartbeats
        sock = self._socks[i]
        for _ in range(_RX_BURST):
            try:
                data, addr = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self._faults[i]["rx_errors"] += 1
                return
            self._on_datagram(i, data, addr)

    def _on_datagram(self, i: int, data: bytes, addr: tuple[str, int]) -> None:
        if self.cfg.peer_only and addr != self._dest[i]:
            self._faults[i]["rx_foreign_address"] += 1
            return
        if self._silenced(i) or self._dropped(i):
            self._faults[i]["rx_dropped_fault"] += 1
            return
        a = self.engine.arrays
        word = (int(a.base_mode[i]), int(a.custom_mode[i]))
        replies, good = self.engine.receive(i, data, self._loss_now())
        if self.cfg.coupled and word != (int(a.base_mode[i]), int(a.custom_mode[i])):
            replies.append(self.engine.heartbeat(i))  # time may stand still: say it now
        if self.cfg.signing_key is not None:
            good = self.engine.links[i].last_signed  # only signed frames may move the link
        if good and not self.cfg.peer_only and (self._udpin[i] or not self._locked[i]):
            self._dest[i] = addr
            self._has_dest[i] = True
            self._locked[i] = True
        for gram in replies:
            self._send(i, gram)

    # ----- API (thread-safe) -----------------------------------------------------------------
    def _call(self, fn: Callable[[], object]) -> object:
        loop = self._loop
        if loop is None or not loop.is_running() or threading.current_thread() is self._thread:
            return fn()
        fut: concurrent.futures.Future = concurrent.futures.Future()

        def run() -> None:
            try:
                fut.set_result(fn())
            except BaseException as exc:
                fut.set_exception(exc)

        loop.call_soon_threadsafe(run)
        return fut.result(timeout=10.0)

    def _index(self, i: int) -> int:
        if not isinstance(i, (int, np.integer)) or not 0 <= i < self.cfg.count:
            raise IndexError(f"vehicle index {i!r} out of range 0..{self.cfg.count - 1}")
        return int(i)

    def endpoint(self, i: int) -> tuple[str, int]:
        """(host, port) vehicle i listens on: where a client sends to."""
        host, port = self._endpoints[self._index(i)]
        return host, port

    def tcp_endpoint(self, i: int) -> tuple[str, int] | None:
        """(host, port) of vehicle i's TCP server, or None without one."""
        return self._tcp_endpoints.get(self._index(i))

    def send_port(self, i: int) -> int | None:
        """Port vehicle i sends to (None in udpin mode)."""
        return self.cfg.sends()[self._index(i)]

    def kill(self, i: int) -> None:
        """Vehicle i goes silent (no tx, rx dropped) until `revive(i)`."""
        i = self._index(i)
        self._call(lambda: self._killed.__setitem__(i, True))

    def revive(self, i: int) -> None:
        """Undo `kill(i)` (and any link cut)."""
        i = self._index(i)

        def run() -> None:
            self._killed[i] = False
            self._cut_until[i] = -math.inf
        self._call(run)

    def cut_link(self, i: int, seconds: float) -> None:
        """Silence vehicle i's link for `seconds` of simulated time."""
        i = self._index(i)
        if not (math.isfinite(seconds) and seconds >= 0):
            raise ValueError(f"cut_link seconds must be >= 0, got {seconds!r}")
        self._call(lambda: self._cut_until.__setitem__(i, self.engine.now_s + seconds))

    def drop_fraction(self, i: int, p: float) -> None:
        """Drop each datagram to/from vehicle i with probability p."""
        i = self._index(i)
        if not (math.isfinite(p) and 0.0 <= p <= 1.0):
            raise ValueError(f"drop fraction must be in [0, 1], got {p!r}")
        self._call(lambda: self._drop_p.__setitem__(i, p))

    def fail_sensor(self, i: int, failed: bool = True) -> None:
        """Stop (or, with failed=False, restore) vehicle i's CHEM readings."""
        i = self._index(i)
        self._call(lambda: self.engine.arrays.sensor_ok.__setitem__(i, not failed))

    def counters(self, i: int) -> dict[str, int]:
        """rx/tx counts and bad-input counts per kind for vehicle i."""
        i = self._index(i)

        def run() -> dict[str, int]:
            c = Counter(self.engine.counters(i))
            c.update(self._faults[i])
            return dict(c)
        return self._call(run)

    def state(self, i: int) -> dict:
        """True state of vehicle i: position, mode, armed, landed state (for tests)."""
        i = self._index(i)
        return self._call(lambda: self._state(i))

    def _state(self, i: int) -> dict:
        eng, a = self.engine, self.engine.arrays
        v = eng.vehicles[i]
        n, e, u = (float(x) for x in a.bodies.pos_m[i])
        lat, lon, alt = neu_to_geodetic(n, e, u, a.origin)
        return {
            "index": i, "sysid": v.sysid, "pos_ne_m": (n, e), "up_m": u, "alt_m": float(alt),
            "lat_deg": float(lat), "lon_deg": float(lon), "height_m": v.height_m,
            "home_ne_m": tuple(float(x) for x in a.home_m[i, :2]),
            "vel_m_s": tuple(float(x) for x in a.bodies.vel_m_s[i]),
            "mode": v.mode_label(), "custom_mode": int(a.custom_mode[i]),
            "armed": v.armed, "landed_state": int(a.landed_state[i]),
            "sensor_ok": bool(a.sensor_ok[i]), "killed": bool(self._killed[i]),
            "sim_time_s": eng.now_s,
        }

    @property
    def sim_time_s(self) -> float:
        """Simulated seconds since the fleet started."""
        return self.engine.now_s
