"""`run_mission`: the MEC twin server end to end.

Open one link per vehicle (`vehicles.connect`, or the embedded emulator fleet for
`vehicles.emulate`), then the run folder; bring the vehicles up in paced waves (heartbeat,
streams, health, arm, take-off to the altitude layer, setpoint stream, OFFBOARD), fly the
rounds. Whatever ends the mission (the stop criterion, the budget, the round limit, a start-up
failure, SIGINT / SIGTERM, an exception), the outermost scope then lands every vehicle this
server ever armed or commanded to take off and retries until each is confirmed landed and
disarmed or the landing timeout passes; each vehicle's end state goes to summary.json and the
closing line, and a vehicle not confirmed down makes the exit code non-zero.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

from pymavlink.dialects.v20 import common as mavlink2

from mavswarm.mission import Mission
from mavswarm.progress import Progress
from mavswarm.signing import unsigned_warning
from mavswarm.twin.fleet_io import FleetIO, LinkOpenError
from mavswarm.twin.fleet_round import FleetRound, RoundSpec, down, heard, settled
from mavswarm.twin.link import Traffic
from mavswarm.twin.radio import check_live_link, link_impairment, radio_plan
from mavswarm.twin.results import RunFolder
from mavswarm.twin.rounds import (
    READVANCE_BLIND,
    READVANCE_S,
    NoVehiclesError,
    RoundLoop,
    RoundsResult,
    live_progress_every,
    warm_core,
)
from mavswarm.twin.startup import startup_failures
from mavswarm.twin.summary import (
    RunReport,
    build_summary,
    closing_line,
    freeze_result,
    traffic_totals,
    vehicle_story,
)
from mavswarm.twin.tlog import TlogWriter
from mavswarm.twin.vehicle_session import TWIN_DECODES, SessionConfig, VehicleSession

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_NOT_DOWN = 0, 1, 2, 3
EXIT_SIGINT, EXIT_SIGTERM = 130, 143
STARTUP_WAVE, COUPLED_STARTUP_WAVE = 50, 200
# streams the twin does not use are turned off on its link (per link, PX4 keeps other links)
UNUSED_STREAMS = (30, 31, 32, 36, 83, 85, 87, 105, 132, 141, 147, 331, 24, 242)
# what a GCS on the forward port shows beyond positions: kept on (Hz) when gcs_forward is set
GCS_STREAMS = ((mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT, 1.0), (mavlink2.MAVLINK_MSG_ID_ATTITUDE, 2.0),
               (mavlink2.MAVLINK_MSG_ID_BATTERY_STATUS, 0.5))
# read only at start-up (health) and landing (landed state): slow them down (vehicle time)
SLOW_STREAMS = ((mavlink2.MAVLINK_MSG_ID_SYS_STATUS, 0.5),
                (mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 0.5))


@dataclass(frozen=True)
class TwinOptions:
    """Server knobs that are not part of the mission (benchmarks and tests tune them).

    telemetry_hz: GLOBAL_POSITION_INT and CHEM rate asked of each vehicle (vehicle time;
    None: 5 Hz, lowered for big fast emulated fleets, see `telemetry_rate_hz`);
    land_wait_s: landing timeout (wall), None = the mission's flight.land_timeout_s;
    startup_timeout_s: wall-clock cap on bringing the swarm up; startup_wave: at most this many
    vehicles between ARM and OFFBOARD at once (0 = all; None = 50, or 200 for the embedded
    client-coupled lockstep, which answers every command at once); stream_off: also turn off the
    streams the twin does not read (on its own link only).
    """

    telemetry_hz: float | None = None
    land_wait_s: float | None = None
    startup_timeout_s: float = 300.0
    startup_wave: int | None = None
    tick_s: float = 0.02
    stream_off: bool = True
    on_round: Callable[[int, object], None] | None = None  # (round, fleet or None): tests' faults
    on_land: Callable[[object], None] | None = None  # (fleet or None) when landing starts
    emulator_in_process: bool = False  # True: the fleet runs as a thread of the server
    # called once the links are open (and the embedded emulator started), before start-up:
    # `mavswarm run` lets its figure workers load matplotlib from there
    on_links_open: Callable[[], None] | None = None
    # called with the run folder once the round loop ended and its files (rounds.csv,
    # trajectories.csv) are complete, before the landing: `mavswarm run` starts drawing there
    on_rounds_end: Callable[[Path], None] | None = None


class MissionAbortError(RuntimeError):
    """The mission cannot go on; `code` is the exit code."""

    def __init__(self, code: int, message: str, reason: str = "start-up failed") -> None:
        super().__init__(message)
        self.code = code
        self.reason = reason


class Stopper:
    """Signal state: the first SIGINT/SIGTERM asks to land, a second one stops waiting."""

    def __init__(self) -> None:
        self.event = asyncio.Event()
        self.hard = asyncio.Event()
        self.code: int | None = None
        self.signal_name = ""
        self.on_trigger: Callable[[], None] | None = None  # wakes the waits

    def trigger(self, code: int, name: str) -> None:
        if self.event.is_set():
            self.hard.set()
        else:
            self.code, self.signal_name = code, name
            self.event.set()
        if self.on_trigger is not None:
            self.on_trigger()


def run_mission(mission: Mission, out_dir: Path, progress: bool = True,
                options: TwinOptions | None = None) -> int:
    """Fly `mission` live and write its run folder to `out_dir`; returns the exit code.
    Raises MissionError (nothing opened, nothing written) when its altitude layers exceed
    flight.max_alt_m, or a link's round trip cannot fit in a round."""
    mission.flight.check_layers(mission.agents.count)
    check_live_link(mission)
    with single_threaded_core():
        return asyncio.run(_run(mission, Path(out_dir), progress, options or TwinOptions()))


@contextlib.contextmanager
def single_threaded_core():
    """Run the core's compiled kernels on one thread (restored after): a live round is one run
    of at most a few thousand agents, where waking numba's thread pool for every call costs
    far more (~1 ms per kernel, more on a loaded machine) than the kernel itself."""
    import numba

    before = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        yield
    finally:
        numba.set_num_threads(before)


def layer_alt_m(mission: Mission, index: int) -> float:
    """Vehicle `index`'s altitude above its home: its own layer (or one of N shared)."""
    return mission.flight.layer_alt_m(index)


# the embedded client-coupled fleet on a clean wire enters OFFBOARD on one setpoint received
# within COM_OF_LOSS_T (wall clock there); real PX4, and a radio that may lose the first
# setpoints, get the full lead (SessionConfig.lead_s, 1 s)
COUPLED_STREAM_LEAD_S = 0.15
TELEMETRY_BUDGET_MSGS_S = 20_000.0  # position + reading messages per wall second, all vehicles
SETPOINT_BUDGET_MSGS_S = 2_000.0  # setpoint re-streams per wall second, all vehicles
PX4_MIN_SETPOINT_HZ = 2.5  # PX4 leaves OFFBOARD below ~2 Hz (COM_OF_LOSS_T, 1 s by default)


def telemetry_rate_hz(mission: Mission, opts: TwinOptions) -> float:
    """The position/reading rate per vehicle (vehicle time): `opts.telemetry_hz`, else 5 Hz,
    lowered (to at least 0.5 Hz) so that an emulated fleet at its speed factor stays within
    TELEMETRY_BUDGET_MSGS_S of wall-clock traffic. The embedded lockstep coalesces the
    telemetry of each jump of simulated time (one position and reading per round), so it
    keeps 5 Hz."""
    if opts.telemetry_hz is not None:
        return opts.telemetry_hz
    em = mission.vehicles.emulate
    if em is None or em.coupled:
        return 5.0
    per_hz = 2 * mission.agents.count * em.speed_factor  # position + reading, wall msgs/s per Hz
    return max(0.5, min(5.0, TELEMETRY_BUDGET_MSGS_S / per_hz))


def restream_rate_hz(mission: Mission) -> float:
    """How often a vehicle's setpoint is re-sent between rounds (server clock):
    `flight.setpoint_rate_hz`, lowered for big fleets so that all of them together stay within
    SETPOINT_BUDGET_MSGS_S, but never below PX4_MIN_SETPOINT_HZ (or the mission's own rate, if
    lower). A thousand vehicles at 10 Hz would be 10,000 frames a second to encode and send
    while nothing changes; each round's new setpoints go out at once whatever this rate."""
    hz = mission.flight.setpoint_rate_hz
    fleet = SETPOINT_BUDGET_MSGS_S / max(1, mission.agents.count)
    return min(hz, max(PX4_MIN_SETPOINT_HZ, fleet))


def stream_plan(mission: Mission, opts: TwinOptions) -> tuple[tuple[int, float], ...]:
    """(message id, rate Hz in vehicle time; 0 = off) the twin asks of every vehicle."""
    hz = telemetry_rate_hz(mission, opts)
    keep = dict(GCS_STREAMS) if mission.gcs_forward else {}
    streams = tuple((mid, keep.get(mid, 0.0)) for mid in UNUSED_STREAMS) if opts.stream_off \
        else ()
    streams += SLOW_STREAMS
    streams += ((mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, hz),)
    if mission.sensor.source == "vehicle":
        streams += ((mavlink2.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT, hz),)
    return streams


def session_config(mission: Mission, index: int, opts: TwinOptions) -> SessionConfig:
    """The session settings of vehicle `index` from the mission's flight section.

    Real autopilots get the stream plan over MAVLink (SET_MESSAGE_INTERVAL, per link); the
    embedded emulator is created with the same plan, so its sessions skip that handshake
    (with a thousand vehicles the default streams would flood the link before it ends);
    emulated ArduPilot vehicles stream nothing until asked, so they get the plan as real ones.
    """
    f = mission.flight
    em = mission.vehicles.emulate
    preset = em is not None and em.autopilot == "px4"
    streams = () if preset else stream_plan(mission, opts)
    return SessionConfig(
        layer_alt_m=layer_alt_m(mission, index), arrival_tolerance_m=f.arrival_tolerance_m,
        setpoint_rate_hz=restream_rate_hz(mission), heartbeat_timeout_s=f.heartbeat_timeout_s,
        virtual_sensor=mission.sensor.source == "virtual", streams=streams,
        stream_lead_s=COUPLED_STREAM_LEAD_S if em is not None and em.coupled
        and not link_impairment(mission)[0].active else None)


def _install_signals(stop: Stopper) -> list[int]:
    loop = asyncio.get_running_loop()
    installed = []
    for sig, code in ((signal.SIGINT, EXIT_SIGINT), (signal.SIGTERM, EXIT_SIGTERM)):
        try:
            loop.add_signal_handler(sig, stop.trigger, code, sig.name)
            installed.append(sig)
        except (RuntimeError, ValueError):  # not the main thread: no signal handling
            pass
    return installed


async def _run(mission: Mission, out_dir: Path, progress: bool, opts: TwinOptions) -> int:
    stop = Stopper()
    installed = _install_signals(stop)
    run = LiveRun(mission, out_dir, opts, progress, stop)
    try:
        return await run.main()
    finally:
        loop = asyncio.get_running_loop()
        for sig in installed:
            loop.remove_signal_handler(sig)
        run.progress.close()
        if run.folder is not None:  # the closing line prints even with --quiet
            print(closing_line(run.report(), out_dir))


class SignalStopError(Exception):
    """A signal asked the waiting to stop (the first one: land; a second: stop landing)."""


class LiveRun:
    """One live run's wiring: links, the fleet round, the run folder, the emulator.

    `main()` opens the links, then the run folder, then flies under one TaskGroup (the
    poll loop beside the mission) and lands in its `finally`; messages arrive through the
    transports' datagram callbacks into `FleetRound.handle`. Every wait polls the fleet round
    with the server's clock (`time.monotonic`) and gives up on a signal (`SignalStopError`).
    """

    def __init__(self, mission: Mission, out_dir: Path, opts: TwinOptions, progress: bool,
                 stop: Stopper) -> None:
        self.mission, self.out_dir, self.opts, self.stop = mission, out_dir, opts, stop
        self.progress = Progress(mission.rounds, "run", enabled=progress,
                                 every=live_progress_every(mission))
        self.mode = "emulate" if mission.vehicles.emulate is not None else "connect"
        self.traffic = Traffic()
        self.folder: RunFolder | None = None
        self.tlog: TlogWriter | None = None
        self.fleet = None  # the embedded emulator (emulate mode)
        self._child = None  # its process, spawned early, until the fleet takes it over
        self.io: FleetIO | None = None
        self.fr: FleetRound | None = None
        self.loop: RoundLoop | None = None
        self.urls: list[str] = []
        self._sockets = None
        self.lockstep = None  # emulated.LockstepControl of a coupled embedded fleet
        self._advanced_s = -math.inf  # when the coupled fleet was last asked to advance
        self._asked_at_ms = -1  # the newest boot time the vehicles had reported then
        self.exit_code: int | None = None
        self.message = ""
        self.stop_reason = ""
        self.stage = "opening the links"
        self.end_states: dict[int, str] = {}
        self.t0 = time.monotonic()
        self.wake = asyncio.Event()  # set when a round completes or a signal arrives
        stop.on_trigger = self.wake.set

    def _error(self, code: int, message: str) -> int:
        self.exit_code, self.message = code, message
        print(f"error: {message}", file=sys.stderr)
        return code

    def report(self) -> RunReport:
        """The frozen report of the run so far (summary.json and the closing line read it)."""
        res = self.loop.result if self.loop is not None else RoundsResult()
        sessions = self.fr.sessions if self.fr is not None else []
        channels = self.io.channels if self.io is not None else None
        starts = self.loop.round_starts if self.loop is not None else []
        rows = self.folder.rows if self.folder is not None else []
        tlog_frames = self.tlog.frames if self.tlog is not None else 0
        files = tuple(f for f in ("summary.json", "rounds.csv", "trajectories.csv",
                                  "mission.tlog", "convergence.png")
                      if self.folder is not None
                      and (f == "summary.json" or (self.folder.dir / f).exists()))
        return RunReport(
            mission=self.mission, mode=self.mode, exit_code=self.exit_code,
            message=self.message, stop_reason=self.stop_reason, **freeze_result(res),
            vehicles=tuple(vehicle_story(sessions, channels, self.urls, starts, self.t0,
                                         self.end_states)),
            traffic=MappingProxyType(traffic_totals(self.io, rows, res.model_tx, tlog_frames)),
            files=files, session_errors=self.fr.session_errors if self.fr is not None else 0,
            session_error=self.fr.session_error if self.fr is not None else "")

    async def main(self) -> int:
        """Open links, then the run folder, then fly; close everything whatever happens."""
        try:
            key = self.mission.signing.secret if self.mission.signing is not None else None
            if self.mission.vehicles.emulate is not None and not self.opts.emulator_in_process:
                from mavswarm.twin.emulator_proc import spawn_child

                self._child = spawn_child()  # it loads the emulator while numba loads here
            warm_core(self.mission)  # before any link: nothing flies while numba loads
            try:
                await self._open_links(key)
            except LinkOpenError as exc:  # nothing flew, nothing is written
                return self._error(EXIT_BAD_INPUT, str(exc))
            if self.opts.on_links_open is not None:
                self.opts.on_links_open()
            try:
                self.folder = RunFolder(self.out_dir)
                self.tlog = TlogWriter(self.folder.tlog_path)
                self.io.attach_tlog(self.tlog)
                self.folder.write_summary(build_summary(self.report()))
            except OSError as exc:
                return self._error(EXIT_FAILED, f"cannot write the run folder {self.out_dir}: "
                                                f"{exc}")
            await self._fly_and_land()
            return self.exit_code
        finally:
            self.close()
            self._write_outputs()

    async def _open_links(self, key: bytes | None) -> None:
        vehicles = self._vehicles(key)
        gcs = [self.mission.gcs_forward] if self.mission.gcs_forward else []
        warning = unsigned_warning(self.urls + gcs)
        if key is None and warning:
            print(f"warning: {warning}", file=sys.stderr, flush=True)
        compids = self._compids()
        sessions = [VehicleSession(i, sysid or 0, session_config(self.mission, i, self.opts),
                                   compid=compids[i])
                    for i, (_, sysid) in enumerate(vehicles)]
        self.fr = FleetRound(sessions, RoundSpec.from_mission(self.mission, self._wave()),
                             stream_counts=self._stream_counts)
        self.io = FleetIO(vehicles, self._on_message, round_traffic=self.traffic,
                          signing_key=key, gcs_forward=self.mission.gcs_forward,
                          compids=compids, on_gcs=self._on_gcs, sockets=self._sockets,
                          decode=TWIN_DECODES, radio=radio_plan(self.mission, sessions),
                          on_link_note=self._on_link_note, on_reconnect=self._on_reconnect)
        await self.io.open()

    def _wave(self) -> int:
        """How many vehicles may be between ARM and OFFBOARD at once (TwinOptions)."""
        if self.opts.startup_wave is not None:
            return self.opts.startup_wave
        em = self.mission.vehicles.emulate
        return COUPLED_STARTUP_WAVE if em is not None and em.coupled else STARTUP_WAVE

    def _on_message(self, index: int, msg: mavlink2.MAVLink_message) -> None:
        fr = self.fr
        fr.handle(index, msg, time.monotonic())
        if fr.in_round and not fr.awaited:
            self.wake.set()

    def _on_link_note(self, index: int, text: str) -> None:
        self.fr.sessions[index].events.append((time.monotonic(), text))

    def _on_reconnect(self, index: int) -> None:
        self.fr.sessions[index].link_reconnected(time.monotonic())

    def _on_gcs(self, msg: mavlink2.MAVLink_message) -> None:
        self.fr.note_gcs(msg, time.monotonic())

    def _stream_counts(self, index: int, msg_ids: tuple[int, ...]) -> dict[int, int]:
        """Frames received so far of each of `msg_ids` on vehicle `index`'s link."""
        msgs = self.io.channels[index].traffic.msgs
        counts = {}
        for mid in msg_ids:
            cls = mavlink2.mavlink_map.get(mid)
            entry = msgs.get(("rx", cls.msgname)) if cls is not None else None
            counts[mid] = entry[0] if entry else 0
        return counts

    def _send(self, msgs) -> int:
        return self.io.send_all(msgs)

    def _compids(self) -> list[int]:
        if self.mission.vehicles.emulate is not None:
            return [1] * self.mission.agents.count
        return [c.compid for c in self.mission.vehicles.connect]

    def _vehicles(self, key: bytes | None) -> list[tuple[str, int | None]]:
        m = self.mission
        if m.vehicles.emulate is None:
            self.urls = [c.url for c in m.vehicles.connect]
            return [(c.url, c.sysid) for c in m.vehicles.connect]
        from mavswarm.twin.emulated import start_fleet

        try:
            child, self._child = self._child, None  # the fleet owns it from here
            self.fleet, self.urls, sysids, self._sockets, self.lockstep = start_fleet(
                m, key, stream_plan(m, self.opts), self.opts.emulator_in_process, child)
        except (OSError, RuntimeError) as exc:
            raise LinkOpenError(f"cannot start the embedded emulator fleet: {exc}") from None
        return list(zip(self.urls, sysids, strict=True))

    # ---- waiting ------------------------------------------------------------------------
    async def until(self, done: Callable[[float], bool], timeout_s: float, *,
                    abort: asyncio.Event | None = None, poll_s: float = 0.02,
                    report: Callable[[], None] | None = None, let_time_pass: bool = False,
                    ) -> bool:
        """Wait until `done(now)` (server clock), False after `timeout_s`; raises SignalStopError
        when `abort` (default: the first signal) is set. `report` runs about twice a second.
        With `let_time_pass`, a coupled lockstep fleet is asked to advance whenever a vehicle
        waits for telemetry only its time brings (`_let_time_pass`)."""
        abort = self.stop.event if abort is None else abort
        deadline = time.monotonic() + timeout_s
        shown = -math.inf
        while True:
            now = time.monotonic()
            if abort.is_set():
                raise SignalStopError(self.stop.signal_name)
            if done(now):
                return True
            if now >= deadline:
                return False
            if let_time_pass:
                self._let_time_pass(now)
            if report is not None and now - shown >= 0.5:
                shown = now
                report()
            self.wake.clear()
            try:
                async with asyncio.timeout(min(poll_s, deadline - now)):
                    await self.wake.wait()
            except TimeoutError:  # the poll period passed: look again
                pass

    def _advance(self) -> None:
        """Ask the coupled fleet for one jump of its time, once the frames sent so far are at
        the vehicles: the ADVANCE is the simulator's clock, out of band, so on a delayed link
        it waits out the radio's longest one-way delay (latency + jitter) and a round's jump
        starts with its setpoints delivered (or lost: that vehicle keeps its last one)."""
        self._advanced_s = time.monotonic()
        radio = self.io.radio if self.io is not None else None
        delay = radio.imp.latency_s + radio.imp.jitter_s if radio is not None else 0.0
        if delay > 0:
            asyncio.get_running_loop().call_later(delay, self._advance_now)
        else:
            self._advance_now()

    def _advance_now(self) -> None:
        if self.lockstep is not None and self.lockstep.sock.fileno() >= 0:  # not yet closed
            self.lockstep.advance()

    def _let_time_pass(self, now: float) -> None:
        """Coupled lockstep, outside the rounds: time stands still, so a vehicle whose last
        fix was lost (climbing, landing, preflight) would never send another; ask the fleet
        to advance at most every READVANCE_S while one waits so (none on a clean run), and
        again only once the last jump is seen to have run (as `RoundLoop._collect`)."""
        if (self.lockstep is None or now - self._advanced_s < READVANCE_S
                or not self.fr.needs_time(now, READVANCE_S)):
            return
        newest = max(s.tel.last_boot_ms for s in self.fr.sessions)
        if newest > self._asked_at_ms or now - self._advanced_s >= READVANCE_BLIND * READVANCE_S:
            self._asked_at_ms = newest  # the last jump ran (or we waited long enough): ask
            self._advance()

    async def _poll_forever(self) -> None:
        """Send what the fleet round has due, every `tick_s` (the poll task)."""
        while True:
            self._send(self.fr.poll(time.monotonic()))
            await asyncio.sleep(self.opts.tick_s)

    # ---- flying and landing -------------------------------------------------------------
    async def _fly_and_land(self) -> None:
        """Fly; then, whatever happened, land (the outermost scope owns the landing)."""
        self.loop = RoundLoop(
            self.mission, self.fr, self.folder, self.traffic, self.progress, send=self._send,
            wait=lambda done, timeout: self.until(done, timeout, poll_s=0.05),
            tlog=self.tlog, vehicle_clock=self._vehicle_clock(),
            on_begin=self._advance if self.lockstep is not None else None,
            on_round=(lambda t: self.opts.on_round(t, self.fleet))
            if self.opts.on_round is not None else None)
        self.loop.radio = self.io.radio
        code = EXIT_FAILED
        async with asyncio.TaskGroup() as tg:
            poller = tg.create_task(self._poll_forever())
            try:
                code = await self._fly_guarded()
            finally:
                try:
                    await self._land()
                finally:
                    poller.cancel()
                    self.exit_code = self._judge_landing(code)

    def _vehicle_clock(self) -> Callable[[], float] | None:
        """rounds.csv's vehicle_time_s: the emulator's sim time (real time and speed-factor
        modes); for the lockstep and real vehicles, the newest boot time they reported."""
        if self.fleet is None or self.lockstep is not None:
            return None
        return lambda: self.fleet.sim_time_s

    async def _fly_guarded(self) -> int:
        """Fly the mission; a signal, an abort or a failure becomes the exit code (landing
        follows in the caller whatever happened)."""
        try:
            await self._fly()
            return EXIT_OK
        except SignalStopError:
            self.message = f"interrupted by {self.stop.signal_name}"
            self.stop_reason = f"interrupted ({self.stop.signal_name})"
            return self.stop.code
        except MissionAbortError as exc:
            self.stop_reason = exc.reason
            return self._error(exc.code, str(exc))
        except Exception as exc:  # whatever failed (a NaN, a full disk): land, then report it
            self.stop_reason = "error"
            return self._error(EXIT_FAILED, f"{self.stage} failed: {_describe(exc)}")

    async def _fly(self) -> None:
        fr, f = self.fr, self.mission.flight
        n = len(fr.sessions)
        need = max(1, math.ceil(f.min_live_fraction * n - 1e-9))
        self.stage = "connecting"
        await self.until(lambda _: fr.all(heard), f.connect_timeout_s,
                         report=self._phases("start-up"), let_time_pass=True)
        now = time.monotonic()
        for s in fr.sessions:
            if not heard(s):  # a TCP link says why (e.g. "connection ... refused")
                why = self.io.link_error(s.index)
                s.give_up(f"never answered within {f.connect_timeout_s:g} s"
                          + (f" ({why})" if why else ""), now)
        n_heard = sum(s.ever_heard for s in fr.sessions)
        if n_heard < need:  # do not arm anything: the swarm cannot fly as planned
            raise MissionAbortError(EXIT_BAD_INPUT, startup_failures(fr.sessions, n_heard, need,
                                                                     "answered", self.urls))
        self.stage = "start-up"
        await self.until(lambda _: fr.all(settled), self.opts.startup_timeout_s,
                         report=self._phases("start-up"), let_time_pass=True)
        self._phases("start-up")(final=True)
        fr.give_up(settled, "start-up timed out in {phase}", time.monotonic())
        live = len(fr.live())
        if live < need:
            raise MissionAbortError(EXIT_BAD_INPUT, startup_failures(fr.sessions, live, need,
                                                                     "ready", self.urls))
        self.stage = "the round loop"
        try:
            await self.loop.run()
        except NoVehiclesError as exc:
            raise MissionAbortError(EXIT_FAILED, f"mission stopped: {exc}",
                                    "no vehicle left") from None
        if self.opts.on_rounds_end is not None:
            self.opts.on_rounds_end(self.folder.dir)

    def _phases(self, stage: str):
        """The progress hook of the waits: report the fleet's phases in `stage`."""
        def report(final: bool = False) -> None:
            ss = self.fr.sessions
            self.progress.phases(stage, [s.phase.value for s in ss],
                                 lost=sum(s.lost for s in ss), final=final)
        return report

    async def _land(self) -> None:
        """Land every vehicle that flew; retry until all are confirmed down, the landing
        timeout passes, or a second signal says stop waiting."""
        self.stage = "landing"
        fr = self.fr
        fr.start_landing(time.monotonic())
        if self.opts.on_land is not None:
            self.opts.on_land(self.fleet)
        timeout = self.opts.land_wait_s
        timeout = self.mission.flight.land_timeout_s if timeout is None else timeout
        try:
            await self.until(lambda _: fr.all(down), timeout, abort=self.stop.hard,
                             report=self._phases("landing"), let_time_pass=True)
        except SignalStopError:  # a second signal: stop waiting, report what is still up
            pass
        finally:
            self._send(fr.poll(time.monotonic()))  # flush the last commands
            self._phases("landing")(final=True)

    def _judge_landing(self, code: int) -> int:
        """Record end states; a vehicle not confirmed down makes a clean exit non-zero."""
        self.end_states = {s.index: s.end_state() for s in self.fr.sessions}
        up = [(i, st) for i, st in self.end_states.items() if st in ("airborne", "unreachable")]
        if not up:
            return code
        listing = ", ".join(f"{i} ({st})" for i, st in up[:50])
        listing += f", ... ({len(up) - 50} more)" if len(up) > 50 else ""
        note = f"{len(up)} vehicle(s) not confirmed landed and disarmed: {listing}"
        print(f"error: {note}", file=sys.stderr)
        self.message = f"{self.message}; {note}" if self.message else note
        return code if code else EXIT_NOT_DOWN

    def _write_outputs(self) -> None:
        """Final summary.json, file close; a write failure is reported, not raised (the CLI
        draws the figures from the files)."""
        if self.folder is None:
            return
        try:
            self.folder.write_summary(build_summary(self.report()))
        except OSError as exc:
            if not self.exit_code:
                self.exit_code = EXIT_FAILED
            print(f"error: cannot write the run folder {self.out_dir}: {exc}", file=sys.stderr)
        finally:
            self.folder.close()

    def close(self) -> None:
        """Close links, the emulator and the tlog (idempotent)."""
        if self.io is not None:
            self.io.close()
        if self.fleet is not None:
            self.fleet.stop()
        if self._child is not None:  # spawned, never handed to a fleet
            from mavswarm.twin.emulator_proc import end_child

            end_child(self._child)
            self._child = None
        if self.lockstep is not None:
            self.lockstep.close()
        if self.tlog is not None:
            self.tlog.close()


def _describe(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.strerror:
        where = f" ({exc.filename})" if exc.filename else ""
        return f"{exc.strerror}{where}"
    return f"{type(exc).__name__}: {exc}"
