"""The embedded emulator fleet for `vehicles.emulate`: `sim_backend.fleet`, on loopback.

By default the fleet runs in a child process (`emulator_proc`), so emulator and server do
not share one interpreter lock; `in_process=True` runs it as a thread of the server.

Vehicles are placed where the offline engine would place run 0's agents (the core's
`initial_positions` with the mission seed) and carry the mission's plume, noise and spill.
Addressing: the server binds one loopback socket per vehicle first; vehicle i listens on an
OS-chosen loopback port and talks only to its server socket (`peer_only`: datagrams from any
other address are dropped, so nobody else can take a vehicle's link over), and the server's
link accepts only vehicle i's address: `udpin:127.0.0.1:<server port>?peer=127.0.0.1:<vehicle
port>`. Vehicles beyond 254 share system ids (each has its own port, so the links stay apart).

With `vehicles.emulate.lockstep` the fleet runs the client-coupled lockstep: simulated time
stands still between the server's rounds and, after each round's setpoints, the server sends
one `ADVANCE` datagram from its control socket (`LockstepControl`) and the fleet jumps as far
as the physics needs (docs/twin.md, "Lockstep").
"""

from __future__ import annotations

import socket

import numpy as np

from mavswarm.core.rng import BatchRng
from mavswarm.core.world import initial_positions
from mavswarm.mission import Mission

# lockstep (rates in vehicle time, which runs ~1 s per round there): heartbeats also go out
# every KEEPALIVE_S of wall time and on every mode change, and the health / landed state are
# read only at start-up and landing (a touchdown makes the landed state due at once; missing
# ones are asked for), so these streams are kept slow: each round carries ~3 of their frames
# for 50 vehicles (at 0.2 / 0.1 / 0.1 Hz it was ~27 beside the round's 100)
LOCKSTEP_RATES_HZ = {0: 0.05, 1: 0.02, 245: 0.02}


def start_positions_xy(mission: Mission) -> np.ndarray:
    """(N, 2) mission-frame start positions: run 0's initial positions of `mavswarm simulate`."""
    rng = BatchRng(mission.seed, 1)
    return initial_positions(mission.agents.count, mission.size_m, rng)[0]


def _server_sockets(n: int) -> list[socket.socket]:
    socks: list[socket.socket] = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            socks.append(s)
            s.bind(("127.0.0.1", 0))
            s.setblocking(False)
    except BaseException:
        for s in socks:
            s.close()
        raise
    return socks


class LockstepControl:
    """The server's side of the coupled lockstep: one loopback socket that asks the fleet to
    advance one round (the fleet accepts the request from this socket's port only)."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.fleet_addr: tuple[str, int] | None = None
        self.requests = 0

    def advance(self) -> None:
        """Ask for one round's jump of simulated time (after the round's setpoints went out)."""
        from sim_backend.fleet import ADVANCE

        self.sock.sendto(ADVANCE, self.fleet_addr)
        self.requests += 1

    def close(self) -> None:
        """Close the socket (idempotent)."""
        self.sock.close()


def start_fleet(mission: Mission, signing_key: bytes | None,
                streams: tuple[tuple[int, float], ...], in_process: bool = False,
                child=None) -> tuple[object, list[str], list[int], list[socket.socket],
                                     LockstepControl | None]:
    """Start the fleet (a child process, or a thread of this one) with the twin's stream plan
    `streams` ((message id, Hz) pairs) as its default rates; returns (fleet, urls, sysids,
    the server's bound sockets, the lockstep control or None). `child`: a process from
    `emulator_proc.spawn_child()`, spawned early, that the fleet takes over. The caller
    stops the fleet and closes the sockets and the control."""
    from mavswarm.twin.emulator_proc import ProcessFleet, end_child
    from sim_backend.fleet import Fleet, FleetConfig
    from sim_backend.streams import DEFAULT_RATES_HZ

    em = mission.vehicles.emulate
    n = mission.agents.count
    homes = start_positions_xy(mission)
    sysids = [i % 254 + 1 for i in range(n)]
    o = mission.origin
    known = set(DEFAULT_RATES_HZ)
    rates = {mid: hz for mid, hz in streams if mid in known}
    chem_hz = rates.pop(251, 1.0)
    if em.autopilot == "ardupilot":  # streams nothing until the sessions ask
        rates, chem_hz = {}, 0.0
    elif em.coupled:  # coalesced per jump: slow what the rounds do not read (vehicle time)
        rates.update(LOCKSTEP_RATES_HZ)
    try:
        socks = _server_sockets(n)
    except BaseException:
        if child is not None:
            end_child(child)
        raise
    ports = [s.getsockname()[1] for s in socks]
    try:
        control = LockstepControl() if em.coupled else None
    except BaseException:
        for s in socks:
            s.close()
        if child is not None:
            end_child(child)
        raise
    cfg = FleetConfig(
        count=n, host="127.0.0.1", listen_ports=[0] * n, send_ports=ports, peer_only=True,
        sysids=sysids,
        origin=(o.lat_deg, o.lon_deg, o.alt_m), homes_ne_m=homes[:, ::-1].copy(),
        speed_factor=em.speed_factor, lockstep=em.coupled, coupled=em.coupled,
        physics_hz=em.physics_hz,
        spill_ne_m=(mission.spill.y_m, mission.spill.x_m), plume=mission.sensor.plume,
        sigma_m=mission.sensor.sigma_m, sensor_rate_hz=chem_hz, gps_noise_m=em.gps_noise_m,
        seed=mission.seed, signing_key=signing_key, stream_rates_hz=rates,
        control_port=control.port if control is not None else None,
        autopilot=em.autopilot, ready_delay_s=em.ready_delay_s)
    fleet = Fleet(cfg) if in_process else ProcessFleet(cfg, child)
    try:
        fleet.start()
        urls = [f"udpin:127.0.0.1:{sp}?peer={host}:{port}"
                for sp, (host, port) in zip(ports, (fleet.endpoint(i) for i in range(n)),
                                            strict=True)]
        if control is not None:
            control.fleet_addr = fleet.control_endpoint()
    except BaseException:
        fleet.stop()
        for s in socks:
            s.close()
        if control is not None:
            control.close()
        raise
    return fleet, urls, sysids, socks, control
