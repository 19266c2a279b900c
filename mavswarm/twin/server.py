"""`run_mission`: the MEC twin server end to end.

Start the embedded emulator fleet (`vehicles.emulate`) or take the mission's URLs
(`vehicles.connect`), open one link per vehicle, bring every vehicle up (heartbeat, streams,
health, arm, take-off to its altitude layer, setpoint stream, OFFBOARD), fly the rounds, then
hold + land + disarm and write the run folder. SIGINT / SIGTERM land the swarm too, flush the
files and return 130 / 143; vehicles that never answer make it return 2 with their list.
"""

from __future__ import annotations

import asyncio
import contextlib
import signal
import sys
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink2

from mavswarm.mission import Mission
from mavswarm.progress import Progress
from mavswarm.twin.fleet_io import FleetIO
from mavswarm.twin.frames import mission_origin
from mavswarm.twin.link import Traffic, signing_key_from_hex
from mavswarm.twin.results import RunFolder
from mavswarm.twin.rounds import NoVehiclesError, RoundLoop, RoundsResult, live_progress_every
from mavswarm.twin.summary import build_summary
from mavswarm.twin.tlog import TlogWriter
from mavswarm.twin.twins import Clock, Twins, landed, settled
from mavswarm.twin.vehicle_session import SessionConfig, VehicleSession

EXIT_OK, EXIT_BAD_INPUT, EXIT_SIGINT, EXIT_SIGTERM = 0, 2, 130, 143
# streams the twin does not use are turned off on its link (per link, PX4 keeps other links)
UNUSED_STREAMS = (30, 31, 32, 36, 83, 85, 87, 105, 132, 141, 147, 331, 24, 242)
# read only at start-up (health) and landing (landed state): slow them down (vehicle time)
SLOW_STREAMS = ((mavlink2.MAVLINK_MSG_ID_SYS_STATUS, 0.5),
                (mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 0.5))


@dataclass(frozen=True)
class TwinOptions:
    """Server knobs that are not part of the mission (benchmarks and tests tune them).

    telemetry_hz: GLOBAL_POSITION_INT and CHEM rate asked of each vehicle (vehicle time);
    land_wait_s: how long (wall) to wait for touchdown after the mission or a signal;
    startup_timeout_s: wall-clock cap on bringing the swarm up; stream_off: also turn off the
    streams the twin does not read (on its own link only).
    """

    telemetry_hz: float = 5.0
    land_wait_s: float = 60.0
    startup_timeout_s: float = 300.0
    tick_s: float = 0.02
    stream_off: bool = True
    on_round: Callable[[int, object], None] | None = None  # (round, fleet or None): tests' faults
    emulator_in_process: bool = False  # True: the fleet runs as a thread of the server


class MissionAbortError(RuntimeError):
    """The mission cannot go on; `code` is the exit code."""

    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code


class Stopper:
    """Signal state: the first SIGINT/SIGTERM asks to land, a second one stops waiting."""

    def __init__(self) -> None:
        self.event = asyncio.Event()
        self.hard = asyncio.Event()
        self.code: int | None = None
        self.signal_name = ""

    def trigger(self, code: int, name: str) -> None:
        if self.event.is_set():
            self.hard.set()
            return
        self.code, self.signal_name = code, name
        self.event.set()


def run_mission(mission: Mission, out_dir: Path, progress: bool = True,
                options: TwinOptions | None = None) -> int:
    """Fly `mission` live and write its run folder to `out_dir`; returns the exit code."""
    return asyncio.run(_run(mission, Path(out_dir), progress, options or TwinOptions()))


def layer_alt_m(mission: Mission, index: int) -> float:
    """Vehicle `index`'s altitude above its home: its own layer."""
    return mission.flight.takeoff_alt_m + index * mission.flight.altitude_step_m


def stream_plan(mission: Mission, opts: TwinOptions) -> tuple[tuple[int, float], ...]:
    """(message id, rate Hz in vehicle time; 0 = off) the twin asks of every vehicle."""
    streams = tuple((mid, 0.0) for mid in UNUSED_STREAMS) if opts.stream_off else ()
    streams += SLOW_STREAMS
    streams += ((mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, opts.telemetry_hz),)
    if mission.sensor.source == "vehicle":
        streams += ((mavlink2.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT, opts.telemetry_hz),)
    return streams


def session_config(mission: Mission, index: int, opts: TwinOptions) -> SessionConfig:
    """The session settings of vehicle `index` from the mission's flight section.

    Real autopilots get the stream plan over MAVLink (SET_MESSAGE_INTERVAL, per link); the
    embedded emulator is created with the same plan, so its sessions skip that handshake
    (with a thousand vehicles the default streams would flood the link before it ends).
    """
    f = mission.flight
    streams = () if mission.vehicles.emulate is not None else stream_plan(mission, opts)
    return SessionConfig(
        layer_alt_m=layer_alt_m(mission, index), arrival_tolerance_m=f.arrival_tolerance_m,
        setpoint_rate_hz=f.setpoint_rate_hz, heartbeat_timeout_s=f.heartbeat_timeout_s,
        virtual_sensor=mission.sensor.source == "virtual", streams=streams)


def _install_signals(stop: Stopper) -> list[int]:
    loop = asyncio.get_running_loop()
    installed = []
    for sig, code in ((signal.SIGINT, EXIT_SIGINT), (signal.SIGTERM, EXIT_SIGTERM)):
        try:
            loop.add_signal_handler(sig, stop.trigger, code, sig.name)
            installed.append(sig)
        except (RuntimeError, ValueError):  # not the main thread
            pass
    return installed


async def _run(mission: Mission, out_dir: Path, progress: bool, opts: TwinOptions) -> int:
    stop = Stopper()
    installed = _install_signals(stop)
    folder = RunFolder(out_dir)
    tlog = TlogWriter(folder.tlog_path)
    traffic = Traffic()
    ctx = _Context(mission, folder, tlog, traffic, opts, progress, stop)
    folder.write_summary(build_summary(ctx))
    try:
        return await ctx.fly_all()
    except (OSError, ValueError, RuntimeError) as exc:  # a port in use, a bad URL, no emulator
        ctx.exit_code, ctx.message = EXIT_BAD_INPUT, f"cannot open the vehicle links: {exc}"
        print(f"error: {ctx.message}", file=sys.stderr)
        return EXIT_BAD_INPUT
    finally:
        ctx.close()
        folder.write_summary(build_summary(ctx))
        folder.close()
        loop = asyncio.get_running_loop()
        for sig in installed:
            loop.remove_signal_handler(sig)
        ctx.progress.close()
        _print_outcome(ctx, out_dir)  # the closing line prints even with --quiet


def _print_outcome(ctx, out_dir: Path) -> None:
    """One closing line on stdout, like `mavswarm simulate` prints."""
    res = ctx.loop.result if ctx.loop is not None else ctx.result
    final = res.final or {}
    lost = sum(1 for s in ctx.twins.sessions if s.lost) if ctx.twins is not None else 0
    print(f"wrote {out_dir}: {res.rounds} rounds ({res.stop_reason}), "
          f"{final.get('within', 0.0):.0%} within {ctx.mission.metrics.arrival_radius_m:g} m, "
          f"mean {final.get('mean_m', float('nan')):.2f} m, {res.model_tx} model tx, "
          f"{lost} vehicle(s) lost, exit {ctx.exit_code}")


class _Context:
    """Everything one live run owns; closes it all in `close()`."""

    def __init__(self, mission, folder, tlog, traffic, opts, progress, stop) -> None:
        self.mission, self.folder, self.tlog, self.traffic = mission, folder, tlog, traffic
        self.opts, self.stop = opts, stop
        self.progress = Progress(mission.rounds, "run", enabled=progress,
                                 every=live_progress_every(mission))
        self.mode = "emulate" if mission.vehicles.emulate is not None else "connect"
        self.origin = mission_origin(mission.origin.lat_deg, mission.origin.lon_deg,
                                     mission.origin.alt_m)
        self.fleet = None
        self.twins: Twins | None = None
        self.loop: RoundLoop | None = None
        self.urls: list[str] = []
        self.result = RoundsResult()
        self.exit_code: int | None = None
        self.message = ""
        self.t0 = time.monotonic()

    async def fly_all(self) -> int:
        key = signing_key_from_hex(self.mission.signing_key) if self.mission.signing_key else None
        vehicles = self._vehicles(key)
        sessions = [VehicleSession(i, sysid or 0, session_config(self.mission, i, self.opts))
                    for i, (_, sysid) in enumerate(vehicles)]
        self.twins = twins = Twins(sessions, Clock(), self.opts.tick_s)
        twins.io = FleetIO(vehicles, twins.on_message, round_traffic=self.traffic,
                           signing_key=key, tlog=self.tlog, gcs_forward=self.mission.gcs_forward)
        await twins.io.open()
        self.loop = RoundLoop(self.mission, twins, self.folder, self.origin, self.traffic,
                              self.progress)
        if self.fleet is not None:
            self.loop.vehicle_clock = lambda: self.fleet.sim_time_s
        if self.opts.on_round is not None:
            self.loop.on_round = lambda t: self.opts.on_round(t, self.fleet)
        ticker = asyncio.create_task(twins.tick_forever())
        try:
            self.exit_code = await self._race(self._fly())
            await self._land()
        finally:
            ticker.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await ticker
        return self.exit_code

    def _vehicles(self, key: bytes | None) -> list[tuple[str, int | None]]:
        m = self.mission
        if m.vehicles.emulate is None:
            self.urls = [c.url for c in m.vehicles.connect]
            return [(c.url, c.sysid) for c in m.vehicles.connect]
        from mavswarm.twin.emulated import start_fleet

        self.fleet, self.urls, sysids = start_fleet(m, key, stream_plan(m, self.opts),
                                                    self.opts.emulator_in_process)
        return list(zip(self.urls, sysids, strict=True))

    async def _race(self, coro) -> int:
        """Run the mission until it ends or a signal arrives (then it is cancelled)."""
        task = asyncio.ensure_future(coro)
        waiter = asyncio.ensure_future(self.stop.event.wait())
        await asyncio.wait({task, waiter}, return_when=asyncio.FIRST_COMPLETED)
        waiter.cancel()
        if not task.done():
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
            self.message = f"interrupted by {self.stop.signal_name}"
            return self.stop.code
        try:
            self.result = task.result()
            return EXIT_OK
        except MissionAbortError as exc:
            self.message = str(exc)
            print(f"error: {exc}", file=sys.stderr)
            return exc.code

    async def _fly(self) -> RoundsResult:
        twins, f = self.twins, self.mission.flight
        await twins.wait_phases(lambda s: s.ever_heard, f.connect_timeout_s,
                                on_poll=self._phases("start-up"))
        silent = [s.index for s in twins.sessions if not s.ever_heard]
        if silent:
            listing = ", ".join(f"{i} ({self.urls[i]})" for i in silent[:20])
            listing += f", ... ({len(silent) - 20} more)" if len(silent) > 20 else ""
            raise MissionAbortError(EXIT_BAD_INPUT, f"{len(silent)} vehicle(s) never answered "
                               f"within {f.connect_timeout_s:g} s: {listing}")
        await twins.wait_phases(settled, self.opts.startup_timeout_s,
                                on_poll=self._phases("start-up"))
        if not twins.live():
            why = Counter(s.failure or s.phase.value for s in twins.sessions)
            listing = "; ".join(f"{n} x {reason}" for reason, n in why.most_common())
            raise MissionAbortError(EXIT_BAD_INPUT, f"no vehicle became ready ({listing})")
        try:
            return await self.loop.run()
        except NoVehiclesError as exc:
            raise MissionAbortError(EXIT_BAD_INPUT, f"mission stopped: {exc}") from None

    def _phases(self, stage: str):
        """The progress hook of `wait_phases`: report the fleet's phases in `stage`."""
        def report(final: bool) -> None:
            ss = self.twins.sessions
            self.progress.phases(stage, [s.phase.value for s in ss],
                                 lost=sum(s.lost for s in ss), final=final)
        return report

    async def _land(self) -> None:
        """Hold + land + disarm every vehicle; wait (bounded) for touchdown."""
        twins = self.twins
        now = twins.clock.now()
        for s in twins.sessions:
            s.start_landing(now)
        waiter = asyncio.ensure_future(twins.wait_phases(landed, self.opts.land_wait_s,
                                                         on_poll=self._phases("landing")))
        hard = asyncio.ensure_future(self.stop.hard.wait())
        await asyncio.wait({waiter, hard}, return_when=asyncio.FIRST_COMPLETED)
        for t in (waiter, hard):
            t.cancel()
        twins.send_due()  # flush the last commands

    def close(self) -> None:
        if self.twins is not None and self.twins.io is not None:
            self.twins.io.close()
        if self.fleet is not None:
            self.fleet.stop()
        self.tlog.close()
