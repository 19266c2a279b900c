"""The live round loop: fresh reports in, the core's `swarm_round`, setpoints out, records.

Round t: the scheme and PSO step run on the snapshot the round before closed (the core's
functions, runs = 1, targets clamped to the map); the fleet round (`fleet_round.FleetRound`,
sans-I/O) turns the moves into setpoints (SET_POSITION_TARGET_GLOBAL_INT), the others hold
theirs; then the loop waits until the fleet round says the round is done (every awaited
vehicle has a fresh report, a reading taken after it reached its setpoint, or the round's
deadline passed) and closes it into the next snapshot. The barrier, the timeouts and the
stale-vehicle rule live in the fleet round; this loop only drives it, calls the core and
records each round (the place where per-round counters are written).

The stop criterion and `within` count the mission's whole swarm: a lost or failed vehicle is
not within the radius (`live` is reported beside it); distances average the live vehicles.

Decision messages of round t, measured: the setpoints of round t plus the reports collected
after them (for `dt` that is the scheme's own radio traffic, 2I per round). Everything else
(telemetry streams, setpoint re-streams, heartbeats, command handshakes) is background.
For `d2d` and `bs` the exchange between UAVs is emulated by the core from the scheme's
rules; the server-to-vehicle MAVLink link then stands for the vehicle's companion computer.
When the links run through a radio (`mavswarm.twin.radio`: dt's lossy or delayed channel,
`vehicles.link`), decision messages are measured frame by frame instead: the frames that
carried the round's reports and setpoints, every lost try included; rounds.csv then also has
the radio's sent / delivered / lost frames per direction, decision and background.
"""

from __future__ import annotations

import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field

import numpy as np

from mavswarm.core.metrics import round_metrics
from mavswarm.core.pso import init_swarm
from mavswarm.core.rng import BatchRng
from mavswarm.core.step import swarm_round
from mavswarm.mission import Mission
from mavswarm.progress import Progress
from mavswarm.twin.emulated import start_positions_xy
from mavswarm.twin.fleet_round import FleetRound, FleetSnapshot, Outgoing
from mavswarm.twin.link import RX, TX, Traffic
from mavswarm.twin.radio import core_scheme
from mavswarm.twin.results import RunFolder

READVANCE_S = 1.0  # lockstep: a round still missing reports asks the emulator again this often
READVANCE_BLIND = 5  # ... and after this many periods even without a sign the last jump ran
Send = Callable[[Outgoing], int]  # sends (vehicle, message) pairs; returns the bytes sent
Wait = Callable[[Callable[[float], bool], float], Awaitable[bool]]  # until done(now) or timeout


@dataclass
class RoundsResult:
    """What the loop did: rounds flown, why it stopped, model transmissions, final metrics."""

    rounds: int = 0
    stop_reason: str = ""
    model_tx: int = 0
    decision_msgs: int = 0
    final: dict = field(default_factory=dict)
    reached_round: int | None = None


class RoundLoop:
    """Runs the mission's rounds over the fleet round; records each round in the run folder.

    `send` moves messages to the vehicles, `wait(done, timeout_s)` waits until `done(now)`,
    `clock` is the server clock the fleet round runs on, `vehicle_clock` the vehicles' time for
    the records (default: the newest boot time the vehicles reported), `on_begin` is called
    after each round's setpoints went out (the embedded emulator's lockstep is asked to
    advance its simulated time there).
    """

    def __init__(self, mission: Mission, fleet: FleetRound, folder: RunFolder,
                 traffic: Traffic, progress: bool | Progress = True, *, send: Send, wait: Wait,
                 clock: Callable[[], float] = time.monotonic, tlog=None,
                 vehicle_clock: Callable[[], float] | None = None,
                 on_begin: Callable[[], None] | None = None,
                 on_round: Callable[[int], None] | None = None) -> None:
        self.m = mission
        self.fleet = fleet
        self.folder = folder
        self.traffic = traffic
        self.tlog = tlog
        self.send, self.wait, self.clock = send, wait, clock
        self.progress = progress if isinstance(progress, Progress) else Progress(
            mission.rounds, "run", enabled=bool(progress), every=live_progress_every(mission))
        self.rng = BatchRng(mission.seed, 1)
        n = mission.agents.count
        self.targets = np.full((1, n, 2), np.nan)
        self.start_xy = start_positions_xy(mission)  # run 0's initial positions (N, 2)
        self.result = RoundsResult()
        self.t0 = time.monotonic()
        self.round_starts: list[float] = []  # clock time at which round t began (0: start-up)
        self.vehicle_clock = vehicle_clock or self._reported_time_s
        self.on_begin = on_begin
        self.on_round = on_round  # optional hook called with t after each recorded round
        self._asked_ms = -1  # the newest boot time reported when the emulator was last asked
        self.scheme = core_scheme(mission)  # dt on a lossy wire: the wire loses the frames
        self.radio = None  # the links' RadioPlan when they run through a radio (server sets it)

    # ---- loop ---------------------------------------------------------------------------
    async def run(self) -> RoundsResult:
        """Initial reports, then rounds until the limit, the stop criterion or the budget."""
        m = self.m
        self.round_starts.append(self.clock())
        snap = await self._start_positions()
        state = init_swarm(snap.pos_m, snap.d_hat_m)
        spent = np.zeros(1, dtype=np.int64)
        self._record(0, snap, model_tx=0, setpoints=(0, 0))
        for t in range(1, m.rounds + 1):
            if m.metrics.stop_at_fraction and self.result.final["within"] >= m.metrics.fraction:
                self.result.stop_reason = "stop criterion"
                break
            out = swarm_round(state, snap.pos_m, snap.d_hat_m, snap.present, self.scheme, m.pso,
                              self.rng, spent, bounds_m=m.size_m)
            if not out.executed[0]:
                self.result.stop_reason = "budget spent"
                break
            state = out.state
            spent += out.tx
            self.round_starts.append(self.clock())
            self.traffic.msgs.clear()
            self.traffic.drops.clear()
            if self.radio is not None:
                self.radio.new_round()
            sent = await self._begin(out.target_m, out.move & snap.live)
            snap = await self._collect(self.m.flight.round_timeout_s)
            self._record(t, snap, model_tx=int(out.tx[0]), setpoints=sent)
        else:
            self.result.stop_reason = "round limit"
        return self.result

    async def _begin(self, target_m: np.ndarray | None, move: np.ndarray | None,
                     timeout_s: float | None = None) -> tuple[int, int]:
        """Open a round on the fleet and send its setpoints; (setpoints sent, their bytes)."""
        msgs = self.fleet.begin_round(target_m, move, self.clock(), timeout_s)
        if not self.fleet.live():
            raise NoVehiclesError("no vehicle is live")
        for i, _ in msgs:
            self.targets[0, i] = target_m[0, i]
        nbytes = self.send(msgs)
        if self.on_begin is not None:
            self._asked_ms = self._newest_boot_ms()
            self.on_begin()
        return len(msgs), nbytes

    def _reported_time_s(self) -> float:
        """The vehicles' clock as the twin sees it: the newest boot time reported (s)."""
        return max(self._newest_boot_ms(), 0) / 1000.0

    def _newest_boot_ms(self) -> int:
        return max((s.tel.last_boot_ms for s in self.fleet.sessions), default=-1)

    def _jump_seen(self) -> bool:
        """Every vehicle still owing its report sent a fix newer than the last ask: the jump
        ran and reached it, so its report is really missing (lost, or it fell back to HOLD)."""
        return all(s.tel.last_boot_ms > self._asked_ms for s in self.fleet.sessions
                   if s.ready and s.awaiting_report)

    async def _start_positions(self) -> FleetSnapshot:
        """The round-0 reports, taken where `mavswarm simulate` starts run 0.

        Emulated vehicles take off there. Real vehicles (`vehicles.connect`) first fly there
        (background traffic of round 0): a row of SITL instances booted side by side would
        otherwise start collinear, and a collinear PSO swarm never leaves its line.
        """
        if self.m.vehicles.emulate is None:
            n = len(self.fleet.sessions)
            w, h = self.m.size_m
            timeout = max(self.m.flight.round_timeout_s, float(np.hypot(w, h)) / 2.0)
            await self._begin(self.start_xy[None, :, :], np.ones((1, n), dtype=bool), timeout)
            await self.wait(self.fleet.round_done, timeout + 1.0)
            self.fleet.end_round(self.clock())
            self.targets[:] = np.nan
        await self._begin(None, None)
        return await self._collect(self.m.flight.round_timeout_s)

    async def _collect(self, timeout_s: float) -> FleetSnapshot:
        """Wait for the round to end (the fleet round's own deadline ends it); with a lockstep
        emulator, ask again when reports are missing and none came in for a period (its time
        stands still otherwise, e.g. after a vehicle fell back to HOLD inside a jump, or a
        report was lost on the wire; while reports still come in, the server is only behind
        reading them, and another jump's telemetry would bury it further), and on a clean
        wire only once the last jump is seen to have run (`_jump_seen`) or after
        READVANCE_BLIND periods: an emulator merely slow under load is not asked twice,
        which would jump twice and shift every vehicle's sensor-noise stream. Through a
        radio, where lost fixes are the norm, the period is the wire's round trip plus
        0.25 s (at most READVANCE_S)."""
        end = self.clock() + timeout_s + 1.0
        awaited = self.fleet.awaited
        blind = 0
        patience, period = READVANCE_BLIND, READVANCE_S
        if self.radio is not None:
            imp = self.radio.imp
            patience, period = 1, min(READVANCE_S, 2 * (imp.latency_s + imp.jitter_s) + 0.25)
        while True:
            left = end - self.clock()
            step = min(left, period) if self.on_begin is not None else left
            if await self.wait(self.fleet.round_done, max(step, 0.0)) or left <= step:
                break
            blind += 1
            if self.fleet.awaited >= awaited and (self._jump_seen() or blind >= patience):
                blind = 0  # no report in the last period, and the last jump ran
                self._asked_ms = self._newest_boot_ms()
                self.on_begin()
            awaited = self.fleet.awaited
        return self.fleet.end_round(self.clock())

    # ---- records ------------------------------------------------------------------------
    def _record(self, t: int, snap: FleetSnapshot, model_tx: int,
                setpoints: tuple[int, int]) -> None:
        met = round_metrics(snap.pos_m, np.asarray(self.m.spill_m), self.m.metrics.arrival_radius_m,
                            present=snap.live)
        final = {k: float(v[0]) for k, v in met.items()}
        live = int(snap.live.sum())
        final["within"] *= live / snap.live.shape[1]  # of the mission's swarm, not of the live
        final["live"] = live
        self.result.final = final
        self.result.rounds = t
        self.result.model_tx += model_tx
        if self.result.reached_round is None and final["within"] >= self.m.metrics.fraction:
            self.result.reached_round = t
        reports = int(snap.present.sum())
        dec_rx, dec_tx = reports, setpoints[0]
        dec_bytes = snap.report_bytes + setpoints[1]
        rx, tx = self.traffic.total(RX), self.traffic.total(TX)
        bg_msgs = bg_bytes = None
        radio = self.radio
        radio_row = radio.round.fields() if radio is not None else {}
        if radio is not None:  # measured on the wire, lost tries included
            dec_rx, dec_tx = radio_row["up_decision_sent"], radio_row["down_decision_sent"]
            dec_bytes = radio.round.decision_bytes()
            bg_msgs = radio_row["up_background_sent"] + radio_row["down_background_sent"]
            bg_bytes = radio.round.background_bytes()
        dec_msgs = dec_rx + dec_tx
        self.result.decision_msgs += dec_msgs if t > 0 else 0
        row = {
            "round": t, "wall_s": time.monotonic() - self.t0,
            "vehicle_time_s": self.vehicle_clock(),
            "live": int(snap.live.sum()), "reports": reports,
            "stale": int((snap.live & ~snap.present).sum()), **final,
            "model_tx": model_tx, "model_tx_cum": self.result.model_tx,
            "decision_rx": dec_rx, "decision_tx": dec_tx, "decision_msgs": dec_msgs,
            "decision_bytes": dec_bytes, "rx_msgs": rx[0], "rx_bytes": rx[1], "tx_msgs": tx[0],
            "tx_bytes": tx[1],
            "background_msgs": rx[0] + tx[0] - dec_msgs if bg_msgs is None else bg_msgs,
            "background_bytes": rx[1] + tx[1] - dec_bytes if bg_bytes is None else bg_bytes,
            "dropped": sum(self.traffic.drops.values()),
            "skipped": int(snap.skipped.sum()),
            "timed_out": int(snap.timed_out) if t > 0 else 0, **radio_row,
        }
        self.folder.add_round(row, self._traj_rows(t, snap))
        if self.tlog is not None:
            self.tlog.flush()  # at least once per round; raises a failed write (full disk)
        status = (f"mean {final['mean_m']:.2f} m, within {final['within']:.1%}, "
                  f"tx {self.result.model_tx}, live {row['live']}/{len(self.fleet.sessions)}")
        if t == 0:
            self.progress.write(f"round 0 (start): {status}")
        else:
            self.progress.update(status=status)
        if self.on_round is not None:
            self.on_round(t)

    def _traj_rows(self, t: int, snap: FleetSnapshot) -> list[tuple]:
        ss = self.fleet.sessions
        idx = [s.index for s in ss]
        pos, tgt = snap.pos_m[0, idx], self.targets[0, idx]
        return list(zip([t] * len(idx), idx, [s.sysid for s in ss], pos[:, 0].tolist(),
                        pos[:, 1].tolist(), snap.alt_m[idx].tolist(),
                        snap.d_hat_m[0, idx].tolist(), snap.present[0, idx].tolist(),
                        tgt[:, 0].tolist(), tgt[:, 1].tolist(), strict=True))


def warm_core(mission: Mission) -> None:
    """Run the core once on a dummy swarm of the mission's size (a throwaway RNG, nothing
    kept): numba loads or compiles its kernels now, before anything flies, not in the first
    live round, where it stalled the event loop and with it the GCS heartbeat (2.4 s quiet,
    7.7 s on a loaded machine: ArduPilot's GCS failsafe, 5 s, put five real copters in LAND)."""
    n = mission.agents.count
    pos, d = np.zeros((1, n, 2)), np.ones((1, n))
    present = np.ones((1, n), dtype=bool)
    swarm_round(init_swarm(pos, d), pos, d, present, mission.scheme, mission.pso, BatchRng(0, 1),
                np.zeros(1, dtype=np.int64), bounds_m=mission.size_m)
    round_metrics(pos, np.asarray(mission.spill_m), mission.metrics.arrival_radius_m,
                  present=present)


def live_progress_every(mission: Mission) -> int:
    """Rounds between plain progress lines of a live run: ~5% of the limit, at most 10."""
    return max(1, min(10, -(-mission.rounds // 20)))


class NoVehiclesError(RuntimeError):
    """No vehicle is left to fly the mission."""
