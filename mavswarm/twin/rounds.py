"""The live round loop: fresh reports in, the core's `swarm_round`, setpoints out, records.

Round t: the scheme and PSO step run on the reports the round before collected (the core's
functions, runs = 1, targets clamped to the map); each vehicle the core moves gets one new
setpoint (SET_POSITION_TARGET_GLOBAL_INT), the others hold theirs; then the loop waits until
every live vehicle has a fresh report (a reading taken after it reached its setpoint), or the
round timeout (wall clock) marks it stale for the next round. A vehicle stale for
`STALE_SKIP_ROUNDS` rounds in a row (it heartbeats but its sensor or position stream failed)
is no longer waited for: it holds, is counted in `skipped`, and is waited for again as soon
as it reports; one bad sensor cannot slow the swarm down to `round_timeout_s` per round.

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
from dataclasses import dataclass, field

import numpy as np

from mavswarm.core.metrics import round_metrics
from mavswarm.core.plume import distance_from_concentration
from mavswarm.core.pso import init_swarm
from mavswarm.core.rng import BatchRng
from mavswarm.core.step import swarm_round
from mavswarm.core.world import sense
from mavswarm.mission import Mission
from mavswarm.progress import Progress
from mavswarm.twin.emulated import start_positions_xy
from mavswarm.twin.frames import geodetic_to_xy, xy_to_geodetic
from mavswarm.twin.link import RX, TX, Traffic
from mavswarm.twin.radio import core_scheme
from mavswarm.twin.results import RunFolder
from mavswarm.twin.twins import Twins


@dataclass
class Snapshot:
    """One round's view: pos (1,N,2) mission frame, d_hat (1,N), present (1,N), live (1,N)."""

    pos_m: np.ndarray
    d_hat_m: np.ndarray
    present: np.ndarray
    live: np.ndarray
    report_bytes: int


@dataclass
class RoundsResult:
    """What the loop did: rounds flown, why it stopped, model transmissions, final metrics."""

    rounds: int = 0
    stop_reason: str = ""
    model_tx: int = 0
    decision_msgs: int = 0
    final: dict = field(default_factory=dict)
    reached_round: int | None = None


STALE_SKIP_ROUNDS = 3


class RoundLoop:
    """Runs the mission's rounds over the twins; records each round in the run folder."""

    def __init__(self, mission: Mission, twins: Twins, folder: RunFolder, origin,
                 traffic: Traffic, progress: bool | Progress = True, tlog=None) -> None:
        self.m = mission
        self.tlog = tlog
        self.timed_out = False
        self.twins = twins
        self.folder = folder
        self.origin = origin
        self.traffic = traffic
        self.progress = progress if isinstance(progress, Progress) else Progress(
            mission.rounds, "run", enabled=bool(progress), every=live_progress_every(mission))
        self.rng = BatchRng(mission.seed, 1)
        self.virtual = mission.sensor.source == "virtual"
        # the virtual sensor is the world model, seeded apart from the decision streams
        self.sensor_rng = BatchRng(mission.seed + 7919, 1)
        n = mission.agents.count
        self.last_pos = np.zeros((1, n, 2))
        self.last_d = np.full((1, n), np.inf)
        self.targets = np.full((1, n, 2), np.nan)
        self.start_xy = start_positions_xy(mission)  # run 0's initial positions (N, 2)
        self.result = RoundsResult()
        self.t0 = time.monotonic()
        self.round_starts: list[float] = []  # clock time at which round t began (0: start-up)
        self.vehicle_clock = lambda: time.monotonic() - self.t0  # sim time when emulated
        self.on_round = None  # optional hook called with t after each recorded round
        self.scheme = core_scheme(mission)  # dt on a lossy wire: the wire loses the frames
        self.radio = None  # the links' RadioPlan when they run through a radio (server sets it)

    # ---- snapshot -----------------------------------------------------------------------
    def snapshot(self) -> Snapshot:
        """Positions and readings of every vehicle now (fresh reports where there are any)."""
        ss = self.twins.sessions
        n = len(ss)
        present = np.zeros((1, n), dtype=bool)
        live = np.zeros((1, n), dtype=bool)
        lat = np.full(n, np.nan)
        lon = np.full(n, np.nan)
        reading = np.full(n, np.nan)
        nbytes = 0
        for s in ss:
            live[0, s.index] = s.ready
            r = s.report
            if r is not None and s.ready:
                present[0, s.index] = True
                lat[s.index], lon[s.index] = r.lat_deg, r.lon_deg
                reading[s.index] = np.nan if r.reading is None else r.reading
                nbytes += r.nbytes
            elif s.tel.pos_boot_ms >= 0:
                lat[s.index], lon[s.index] = s.tel.lat_deg, s.tel.lon_deg
        known = np.isfinite(lat)
        pos = self.last_pos.copy()
        pos[0, known] = geodetic_to_xy(lat[known], lon[known], self.origin)
        d = self.last_d.copy()
        if self.virtual:
            d_all = sense(pos, np.asarray(self.m.spill_m), self.m.sensor.sigma_m, self.sensor_rng)
            d = np.where(present, d_all, d)
        else:
            d_new = distance_from_concentration(reading, self.m.sensor.plume)[None, :]
            d = np.where(present, d_new, d)
        self.last_pos, self.last_d = pos, d
        return Snapshot(pos, d, present, live, nbytes)

    # ---- loop ---------------------------------------------------------------------------
    async def run(self) -> RoundsResult:
        """Initial reports, then rounds until the limit, the stop criterion or the budget."""
        m = self.m
        self.round_starts.append(self.twins.clock.now())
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
            self.round_starts.append(self.twins.clock.now())
            self.traffic.msgs.clear()
            self.traffic.drops.clear()
            if self.radio is not None:
                self.radio.new_round()
            sent = self._send_targets(out.target_m, out.move & snap.live)
            snap = await self._collect(self.twins.live())
            self._record(t, snap, model_tx=int(out.tx[0]), setpoints=sent)
        else:
            self.result.stop_reason = "round limit"
        return self.result

    async def _start_positions(self) -> Snapshot:
        """The round-0 reports, taken where `mavswarm simulate` starts run 0.

        Emulated vehicles take off there. Real vehicles (`vehicles.connect`) first fly there
        (background traffic of round 0): a row of SITL instances booted side by side would
        otherwise start collinear, and a collinear PSO swarm never leaves its line.
        """
        live = self.twins.live()
        if self.m.vehicles.emulate is None:
            start = self.start_xy[None, :, :]
            move = np.zeros((1, len(self.twins.sessions)), dtype=bool)
            move[0, live] = True
            self._send_targets(start, move)
            w, h = self.m.size_m
            timeout = max(self.m.flight.round_timeout_s, float(np.hypot(w, h)) / 2.0)
            await self.twins.wait_reports(live, timeout)
            self.targets[:] = np.nan
        now = self.twins.clock.now()
        for i in self.twins.live():
            self.twins.sessions[i].begin_round(None, now)
        return await self._collect(self.twins.live())

    def _send_targets(self, target_m: np.ndarray, move: np.ndarray) -> tuple[int, int]:
        """begin_round on every live vehicle; returns (setpoints sent, their bytes)."""
        lat, lon = xy_to_geodetic(target_m[0], self.origin)
        now = self.twins.clock.now()
        channels = self.twins.io.channels
        count = nbytes = 0
        for s in self.twins.sessions:
            if not s.ready:
                continue
            i = s.index
            if move[0, i]:
                self.targets[0, i] = target_m[0, i]
                msg = s.begin_round((float(lat[i]), float(lon[i])), now)
                nbytes += channels[i].send(msg)
                count += 1
            else:
                s.begin_round(None, now)
        return count, nbytes

    async def _collect(self, members: list[int]) -> Snapshot:
        if not members:
            raise NoVehiclesError("no vehicle is live")
        ss = self.twins.sessions
        wait = [i for i in members if ss[i].stale_rounds < STALE_SKIP_ROUNDS]
        self.timed_out = not await self.twins.wait_reports(wait, self.m.flight.round_timeout_s)
        now = self.twins.clock.now()
        for i in members:
            s = ss[i]
            if s.report is not None:
                if s.stale_rounds >= STALE_SKIP_ROUNDS:
                    s.events.append((now, "reporting again"))
                s.stale_rounds = 0
            elif s.ready:
                s.stale_rounds += 1
                if s.stale_rounds == STALE_SKIP_ROUNDS:
                    s.events.append((now, "stale: no longer waited for"))
        return self.snapshot()

    # ---- records ------------------------------------------------------------------------
    def _record(self, t: int, snap: Snapshot, model_tx: int, setpoints: tuple[int, int]) -> None:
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
            "skipped": sum(1 for s in self.twins.sessions
                           if s.ready and s.stale_rounds >= STALE_SKIP_ROUNDS),
            "timed_out": int(self.timed_out) if t > 0 else 0, **radio_row,
        }
        self.folder.add_round(row, self._traj_rows(t, snap))
        if self.tlog is not None:
            self.tlog.flush()  # at least once per round; raises a failed write (full disk)
        status = (f"mean {final['mean_m']:.2f} m, within {final['within']:.1%}, "
                  f"tx {self.result.model_tx}, live {row['live']}/{len(self.twins.sessions)}")
        if t == 0:
            self.progress.write(f"round 0 (start): {status}")
        else:
            self.progress.update(status=status)
        if self.on_round is not None:
            self.on_round(t)

    def _traj_rows(self, t: int, snap: Snapshot) -> list[tuple]:
        rows = []
        for s in self.twins.sessions:
            i = s.index
            rows.append((t, i, s.sysid, snap.pos_m[0, i, 0], snap.pos_m[0, i, 1], s.tel.alt_m,
                         snap.d_hat_m[0, i], bool(snap.present[0, i]), self.targets[0, i, 0],
                         self.targets[0, i, 1]))
        return rows


def live_progress_every(mission: Mission) -> int:
    """Rounds between plain progress lines of a live run: ~5% of the limit, at most 10."""
    return max(1, min(10, -(-mission.rounds // 20)))


class NoVehiclesError(RuntimeError):
    """No vehicle is left to fly the mission."""
