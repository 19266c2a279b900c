"""The fleet round, sans-I/O: full rounds, round timeouts, a stale vehicle, lost/rejoin and
landing, driven against the emulator's socket-free engine in memory on one fake clock (the
engine's simulated time is the server clock here). No sockets, no sleeping."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mavswarm.core.plume import Plume, distance_from_concentration
from mavswarm.geodesy import mission_origin
from mavswarm.twin.fleet_round import STALE_SKIP_ROUNDS, FleetRound, RoundSpec, down, settled
from mavswarm.twin.link import Link
from mavswarm.twin.vehicle_session import (
    LOST_STARTUP_GRACE_S,
    Phase,
    SessionConfig,
    VehicleSession,
)
from sim_backend.config import FleetConfig
from sim_backend.engine import Engine

ORIGIN = (47.397742, 8.545594, 488.0)
SPILL_XY = (40.0, 30.0)  # x east, y north


class Harness:
    """FleetRound <-> Engine through codecs in memory; `cut` vehicles hear and say nothing."""

    def __init__(self, n: int, virtual: bool = False, round_timeout_s: float = 5.0) -> None:
        homes = [[0.0, 8.0 * i] for i in range(n)]  # north, east
        self.engine = Engine(FleetConfig(count=n, origin=ORIGIN, homes_ne_m=homes, lockstep=True,
                                         listen_ports=[0] * n, send_ports=[None] * n,
                                         spill_ne_m=SPILL_XY[::-1], sensor_rate_hz=5.0,
                                         stream_rates_hz={"GLOBAL_POSITION_INT": 5.0}))
        cfg = SessionConfig(layer_alt_m=5.0, virtual_sensor=virtual)
        self.sessions = [VehicleSession(i, i + 1, cfg) for i in range(n)]
        self.plume = Plume()
        spec = RoundSpec(mission_origin(*ORIGIN), SPILL_XY, virtual, 1.0, self.plume,
                         round_timeout_s, seed=3)
        self.fr = FleetRound(self.sessions, spec)
        self.links = [Link(expected_sysid=i + 1) for i in range(n)]
        self.cut: set[int] = set()

    @property
    def now(self) -> float:
        return self.engine.now_s

    def send(self, msgs) -> None:
        for i, m in msgs:
            if i in self.cut:
                continue
            replies, _ = self.engine.receive(i, self.links[i].pack(m), self.now)
            for gram in replies:
                self._deliver(i, gram)

    def _deliver(self, i: int, gram: bytes) -> None:
        if i not in self.cut:
            for m in self.links[i].receive(gram):
                self.fr.handle(i, m, self.now)

    def step(self) -> None:
        self.send(self.fr.poll(self.now))
        for i, gram in self.engine.tick(self.now):
            self._deliver(i, gram)

    def run_until(self, cond, max_s: float) -> bool:
        end = self.now + max_s
        while self.now < end:
            self.step()
            if cond():
                return True
        return False

    def start(self) -> None:
        assert self.run_until(lambda: self.fr.all(settled), 60.0)
        assert len(self.fr.live()) == len(self.sessions)

    def round(self, targets_xy, max_s: float = 30.0):
        n = len(self.sessions)
        move = np.ones((1, n), dtype=bool)
        t = None if targets_xy is None else np.asarray(targets_xy, dtype=float)[None]
        began = self.now
        self.send(self.fr.begin_round(t, None if t is None else move, began))
        assert self.run_until(lambda: self.fr.round_done(self.now), max_s)
        return began, self.fr.end_round(self.now)


def true_xy(h: Harness, i: int) -> np.ndarray:
    n, e = h.engine.arrays.bodies.pos_m[i, :2]
    return np.array([e, n])


@pytest.mark.parametrize("virtual", [False, True])
def test_full_rounds_fly_to_the_targets_and_report_fresh_distances(virtual):
    h = Harness(3, virtual=virtual)
    h.start()
    _, snap = h.round(None)  # round 0: where they are
    assert snap.present.all() and not snap.timed_out
    for k in range(3):
        targets = [[5.0 + 3 * k, 4.0], [12.0, 10.0 - k], [20.0, 2.0 * k]]
        _, snap = h.round(targets)
        assert snap.present.all() and snap.live.all() and not snap.timed_out
        for i in range(3):
            assert np.hypot(*(snap.pos_m[0, i] - targets[i])) <= 1.0 + 1e-6
            assert np.hypot(*(true_xy(h, i) - targets[i])) <= 1.0 + 1e-6
            d_true = np.hypot(*(true_xy(h, i) - SPILL_XY))
            # sigma 1 m noise (vehicle: through the plume inversion; virtual: the world model)
            assert abs(snap.d_hat_m[0, i] - d_true) < 6.0
    assert snap.pos_m.shape == (1, 3, 2) and snap.d_hat_m.shape == (1, 3)


def test_vehicle_readings_pass_through_the_plume_inversion_once():
    h = Harness(2)
    h.start()
    _, snap = h.round([[3.0, 3.0], [9.0, 9.0]])
    readings = np.array([s.report.reading for s in h.sessions])
    expected = distance_from_concentration(readings, h.plume)
    assert np.allclose(snap.d_hat_m[0], expected)


def test_a_failed_sensor_times_out_then_is_skipped_then_awaited_again():
    h = Harness(3, round_timeout_s=4.0)
    h.start()
    h.round(None)
    h.engine.arrays.sensor_ok[1] = False
    for k in range(STALE_SKIP_ROUNDS):
        began, snap = h.round([[4.0 + k, 4.0], [10.0, 10.0], [16.0, 2.0]])
        assert snap.timed_out and h.now - began >= 4.0 - 1e-9
        assert snap.present[0].tolist() == [True, False, True]
        assert snap.stale[0].tolist() == [False, True, False]
    assert snap.skipped.tolist() == [False, True, False]
    assert any(e == "stale: no longer waited for" for _, e in h.sessions[1].events)
    began, snap = h.round([[6.0, 5.0], [10.0, 10.0], [16.0, 3.0]])
    assert not snap.timed_out and h.now - began < 4.0  # not waited for any more
    assert snap.present[0].tolist() == [True, False, True]
    h.engine.arrays.sensor_ok[1] = True
    began, snap = h.round([[7.0, 5.0], [11.0, 10.0], [16.0, 4.0]])
    assert snap.present.all() and h.sessions[1].stale_rounds == 0
    assert any(e == "reporting again" for _, e in h.sessions[1].events)


def test_round_deadline_is_exact_on_the_passed_clock():
    h = Harness(2, round_timeout_s=3.0)
    h.start()
    h.cut.add(0)  # vehicle 0 hears nothing and says nothing
    began = h.now
    h.send(h.fr.begin_round(None, None, began))
    assert not h.fr.round_done(began + 2.999)
    assert h.fr.round_done(began + 3.0) and h.fr.timed_out


def test_lost_vehicle_leaves_the_rounds_and_rejoins():
    h = Harness(3)
    h.start()
    h.round(None)
    h.cut.add(2)
    assert h.run_until(lambda: h.sessions[2].lost, 10.0)
    assert h.fr.live() == [0, 1]
    began, snap = h.round([[4.0, 4.0], [10.0, 10.0], [16.0, 2.0]])
    assert not snap.timed_out and snap.live[0].tolist() == [True, True, False]
    assert snap.lost[0].tolist() == [False, False, True]
    h.cut.clear()
    assert h.run_until(lambda: not h.sessions[2].lost and h.sessions[2].ready, 10.0)
    assert [e for _, e in h.sessions[2].events][-1] == "rejoined"
    _, snap = h.round([[5.0, 4.0], [10.0, 11.0], [15.0, 2.0]])
    assert snap.present.all()


def test_landing_confirms_every_vehicle_down_and_disarmed():
    h = Harness(3)
    h.start()
    h.round([[4.0, 4.0], [10.0, 10.0], [16.0, 2.0]])
    h.fr.start_landing(h.now)
    assert h.run_until(lambda: h.fr.all(down), 60.0)
    assert [s.end_state() for s in h.sessions] == ["landed"] * 3
    assert not h.engine.arrays.bodies.armed.any()
    h.step()  # the next poll records it
    assert all(s.phase is Phase.DONE for s in h.sessions)
    assert all(e == "landed" for s in h.sessions for _, e in s.events[-1:])


def test_a_vehicle_lost_while_landing_is_not_counted_down_until_it_is():
    h = Harness(2)
    h.start()
    h.cut.add(1)
    h.fr.start_landing(h.now)
    assert h.run_until(lambda: down(h.sessions[0]), 60.0)
    assert h.run_until(lambda: h.sessions[1].lost, 10.0)
    assert not down(h.sessions[1]) and h.sessions[1].end_state() == "unreachable"
    h.cut.clear()  # it comes back: landed like the others
    assert h.run_until(lambda: h.fr.all(down), 90.0)
    assert h.sessions[1].end_state() == "landed"


def test_a_vehicle_lost_before_it_flew_is_waited_for_then_given_up():
    """Start-up does not write off a vehicle at its first heartbeat timeout (a stalled link or
    emulator comes back): it is given up only LOST_STARTUP_GRACE_S later, unflown."""
    h = Harness(2)
    h.fr.spec = dataclasses.replace(h.fr.spec, startup_wave=1)
    for s in h.sessions:
        s.may_arm = False  # the pacer hands out one token: vehicle 1 waits behind vehicle 0
    assert h.run_until(lambda: all(s.phase is Phase.PREFLIGHT for s in h.sessions), 10.0)
    h.cut.add(1)
    s1 = h.sessions[1]
    assert h.run_until(lambda: s1.lost, 10.0)
    lost_at = h.now
    assert not s1.flown and not settled(s1)
    assert h.run_until(lambda: settled(s1), LOST_STARTUP_GRACE_S + 5.0)
    assert h.now - lost_at >= LOST_STARTUP_GRACE_S - 0.1
    assert s1.phase is Phase.FAILED and s1.failure.startswith("lost before arming")
    assert s1.end_state() == "not_flown" and not h.engine.arrays.bodies.armed[1]


def test_a_vehicle_lost_before_it_flew_that_rejoins_in_time_starts_up():
    h = Harness(2)
    h.fr.spec = dataclasses.replace(h.fr.spec, startup_wave=1)
    for s in h.sessions:
        s.may_arm = False
    assert h.run_until(lambda: all(s.phase is Phase.PREFLIGHT for s in h.sessions), 10.0)
    h.cut.add(1)
    assert h.run_until(lambda: h.sessions[1].lost, 10.0)
    assert not h.run_until(lambda: settled(h.sessions[1]), LOST_STARTUP_GRACE_S / 2)
    h.cut.clear()
    h.start()  # both ready
    assert [e for _, e in h.sessions[1].events if e in ("lost", "rejoined")] == [
        "lost", "rejoined"]


def test_a_coupled_jump_emits_only_the_vehicles_asked_and_keeps_the_rest_due():
    """Between rounds the coupled fleet reports the busy vehicles (and a share of the idle
    ones); an idle vehicle's streams stay due and go out with a later jump."""
    n = 3
    eng = Engine(FleetConfig(count=n, origin=ORIGIN, homes_ne_m=[[0.0, 8.0 * i] for i in range(n)],
                             lockstep=True, listen_ports=[0] * n, send_ports=[None] * n))
    eng.can_send = np.ones(n, dtype=bool)
    eng.advance(0.0, 0.0, eng.now_s + 2.0)  # everything once
    only0 = np.array([True, False, False])
    sent = eng.advance(0.0, 0.0, eng.now_s + 2.0, emit=only0)
    assert sent and {i for i, _ in sent} == {0}
    later = eng.advance(0.0, 0.0, eng.now_s + 0.1)
    assert {i for i, _ in later} == {0, 1, 2}
