"""The twin's vehicle session, sans-I/O: against pure inputs and against the emulator's
socket-free engine through an in-memory pipe (no sockets, no sleeping)."""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from mavswarm.geodesy import geodetic_to_xy, mission_origin, xy_to_geodetic
from mavswarm.twin.link import Link
from mavswarm.twin.vehicle_session import Phase, SessionConfig, VehicleSession
from sim_backend.config import FleetConfig
from sim_backend.engine import Engine

ORIGIN = (47.397742, 8.545594, 488.0)


class Pipe:
    """Engine (vehicle side) <-> twin sessions, in memory, on the engine's simulated clock."""

    def __init__(self, n: int, cfg: SessionConfig, **fleet) -> None:
        self.engine = Engine(FleetConfig(count=n, origin=ORIGIN, **fleet))
        self.links = [Link(expected_sysid=i + 1) for i in range(n)]
        self.sessions = [VehicleSession(i, i + 1, cfg) for i in range(n)]

    def step(self) -> None:
        t = self.engine.now_s
        for s in self.sessions:
            for m in s.poll(t):
                self._to_vehicle(s.index, self.links[s.index].pack(m), t)
        for i, gram in self.engine.tick(t):
            for m in self.links[i].receive(gram):
                self.sessions[i].handle(m, self.engine.now_s)

    def _to_vehicle(self, i: int, data: bytes, t: float) -> None:
        replies, _ = self.engine.receive(i, data, t)
        for gram in replies:
            for m in self.links[i].receive(gram):
                self.sessions[i].handle(m, t)

    def run_until(self, cond, max_s: float) -> bool:
        end = self.engine.now_s + max_s
        while self.engine.now_s < end:
            self.step()
            if cond():
                return True
        return False


def test_startup_round_and_landing_against_the_emulator_engine():
    cfg = SessionConfig(layer_alt_m=6.0, setpoint_rate_hz=10.0)
    pipe = Pipe(2, cfg, homes_ne_m=[[0.0, 0.0], [10.0, 0.0]])
    # the engine only answers once the twin has talked to it (udpin-like); kick with heartbeats
    hb = mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
    for s in pipe.sessions:
        pipe._to_vehicle(s.index, pipe.links[s.index].pack(hb), 0.0)
    assert pipe.run_until(lambda: all(s.ready for s in pipe.sessions), 60.0)
    for s in pipe.sessions:
        assert abs(s.tel.rel_alt_m - 6.0) < 1.2
        assert any(e == "offboard" for _, e in s.events)
    o = mission_origin(*ORIGIN)
    target = np.array([[4.0, 3.0], [-3.0, 14.0]])  # x east, y north
    lat, lon = xy_to_geodetic(target, o)
    for s in pipe.sessions:
        sp = s.begin_round((float(lat[s.index]), float(lon[s.index])), pipe.engine.now_s)
        assert sp.coordinate_frame == mavlink2.MAV_FRAME_GLOBAL_INT
        assert abs(sp.alt - (s.tel.home_alt_m + 6.0)) < 1e-3
        pipe._to_vehicle(s.index, pipe.links[s.index].pack(sp), pipe.engine.now_s)
    assert pipe.run_until(lambda: all(s.report is not None for s in pipe.sessions), 20.0)
    for s in pipe.sessions:
        r = s.report
        xy = geodetic_to_xy(r.lat_deg, r.lon_deg, o)
        assert np.hypot(*(xy - target[s.index])) <= cfg.arrival_tolerance_m + 1e-6
        assert r.reading is not None and r.reading > 0 and r.boot_ms >= s.arrived_boot_ms
    for s in pipe.sessions:
        s.start_landing(pipe.engine.now_s)
    assert pipe.run_until(lambda: all(s.phase is Phase.DONE for s in pipe.sessions), 60.0)
    assert all(not s.tel.armed for s in pipe.sessions)
    labels = [r.label for r in pipe.sessions[0].commands.log]
    assert labels[-3:] == ["hold", "land", "disarm"] or labels[-2:] == ["hold", "land"]


def test_a_vehicle_confirmed_down_is_not_undone_by_an_overtaken_armed_heartbeat():
    """On a jittery link an armed HEARTBEAT sent before the disarm can arrive after it: once
    confirmed landed and disarmed, the end state stays `landed` unless a HEARTBEAT says armed
    more than REARM_AFTER_DOWN_S later (then the vehicle flies again: `airborne`)."""
    from mavswarm.twin.session_safety import REARM_AFTER_DOWN_S

    cfg = SessionConfig(layer_alt_m=6.0, setpoint_rate_hz=10.0)
    pipe = Pipe(1, cfg)
    hb = mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
    pipe._to_vehicle(0, pipe.links[0].pack(hb), 0.0)
    s = pipe.sessions[0]
    assert pipe.run_until(lambda: s.ready, 60.0)
    s.start_landing(pipe.engine.now_s)
    assert pipe.run_until(lambda: s.phase is Phase.DONE, 60.0)
    assert s.end_state() == "landed"
    t = pipe.engine.now_s
    _feed_heartbeat(s, t + 0.3 * REARM_AFTER_DOWN_S, armed=True)  # overtaken on the wire
    assert s.tel.armed and s.end_state() == "landed"
    _feed_heartbeat(s, t + 2.0 * REARM_AFTER_DOWN_S, armed=True)  # armed again, for real
    assert s.end_state() == "airborne"


def _feed_heartbeat(s: VehicleSession, now: float, mode=(4, 3), armed=False) -> None:
    base = 1 | (128 if armed else 0)
    s.handle(_from(mavlink2.MAVLink_heartbeat_message(2, 12, base, mode[0] << 16 | mode[1] << 24,
                                                       3, 3)), now)


_VEHICLE = Link(src_system=1, src_component=1)
_RX = Link()


def _from(msg):
    return _RX.receive(_VEHICLE.pack(msg))[0]


def _ready_for_arming(s: VehicleSession) -> None:
    _feed_heartbeat(s, 0.0)
    s.handle(_from(mavlink2.MAVLink_global_position_int_message(
        100, 473977420, 85455940, 488000, 0, 0, 0, 0, 0)), 0.0)
    s.commands.clear()


def test_arm_rejection_is_reported_with_its_mav_result_and_retried():
    s = VehicleSession(0, 1, SessionConfig(step_attempts=3, lead_s=1.0))
    _ready_for_arming(s)
    t = 0.0
    for _ in range(3):
        sent = []
        while not sent:
            t += 0.1
            _feed_heartbeat(s, t)
            sent = [m for m in s.poll(t) if m.get_type() == "COMMAND_LONG" and m.command == 400]
        s.handle(_from(mavlink2.MAVLink_command_ack_message(400, mavlink2.MAV_RESULT_DENIED)), t)
    # it was commanded to arm: it is landed (and confirmed down) like every vehicle that flew
    assert s.phase is Phase.LANDING and s.failure == "arm: DENIED" and s.must_land
    rejected = [e for _, e in s.events if "rejected" in e]
    assert rejected == ["arm rejected: DENIED"] * 3


def test_missing_ack_is_retried_then_timeout_recorded():
    s = VehicleSession(0, 1, SessionConfig(retry_s=0.5, attempts=3, step_attempts=1))
    _ready_for_arming(s)
    sends = []
    for k in range(1, 40):
        t = k * 0.1
        _feed_heartbeat(s, t)
        sends += [m for m in s.poll(t) if m.get_type() == "COMMAND_LONG" and m.command == 400]
    assert [m.confirmation for m in sends] == [0, 1, 2]
    assert s.commands.log[-1].result == "TIMEOUT" and s.failure == "arm: TIMEOUT"


def test_heartbeat_watchdog_marks_lost_then_rejoined():
    s = VehicleSession(0, 1, SessionConfig(heartbeat_timeout_s=3.0))
    _feed_heartbeat(s, 0.0)
    s.poll(2.9)
    assert not s.lost
    s.poll(3.2)
    assert s.lost and s.events[-1] == (3.2, "lost")
    _feed_heartbeat(s, 5.0)
    assert not s.lost and s.events[-1] == (5.0, "rejoined")


def test_foreign_component_and_gcs_heartbeats_do_not_count_as_the_vehicle():
    s = VehicleSession(0, 1, SessionConfig())
    gcs = mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
    s.handle(_from(gcs), 0.0)
    assert not s.ever_heard


def test_stream_plan_is_confirmed_and_resent_until_the_rates_drop_before_arming():
    s = VehicleSession(0, 1, SessionConfig(streams=((30, 0.0), (33, 5.0))))
    _feed_heartbeat(s, 0.0)
    s.handle(_from(mavlink2.MAVLink_global_position_int_message(
        100, 473977420, 85455940, 488000, 0, 0, 0, 0, 0)), 0.0)
    s.commands.clear()  # as if every SET_MESSAGE_INTERVAL was acknowledged
    s.check_streams({30: 0}, 0.0)
    s.check_streams({30: 98}, 1.0)  # ATTITUDE still at 98 Hz: asked again
    assert not s.streams_confirmed and s.events[-1][1] == "streams re-sent: [30]"
    resent = [m for m in s.poll(1.0) if m.get_type() == "COMMAND_LONG"]
    assert [(m.command, m.param1, m.param2) for m in resent] == [(511, 30.0, -1.0)]
    s.commands.clear()
    _feed_heartbeat(s, 1.1)
    assert not any(m.get_type() == "COMMAND_LONG" and m.command == 400 for m in s.poll(1.1))
    s.check_streams({30: 99}, 2.2)  # it stopped: confirmed, and only now may it arm
    assert s.streams_confirmed
    _feed_heartbeat(s, 2.3)
    assert any(m.get_type() == "COMMAND_LONG" and m.command == 400 for m in s.poll(2.3))


def test_start_up_is_paced_in_waves():
    from mavswarm.twin.fleet_round import FleetRound, RoundSpec

    sessions = [VehicleSession(i, i + 1, SessionConfig()) for i in range(7)]
    spec = RoundSpec(mission_origin(*ORIGIN), (0.0, 0.0), True, 1.0, None, 10.0, 0,
                     startup_wave=3)
    fr = FleetRound(sessions, spec)
    for s in sessions:
        s.phase = Phase.PREFLIGHT
    fr.poll(0.0)
    assert [s.may_arm for s in sessions] == [True] * 3 + [False] * 4
    sessions[0].phase = Phase.READY  # one is through: the next may arm
    sessions[1].phase = Phase.CLIMBING
    fr.poll(0.1)
    assert [s.may_arm for s in sessions] == [True] * 4 + [False] * 3


def test_stream_lead_before_offboard_is_configurable():
    """The setpoint stream's lead before DO_SET_MODE OFFBOARD: PX4's 1 s by default, shorter
    with `stream_lead_s` (the embedded lockstep emulator on a clean wire needs one setpoint
    within COM_OF_LOSS_T); the vehicle enters OFFBOARD either way, the lead apart."""
    took = {}
    for lead in (None, 0.15):
        cfg = SessionConfig(layer_alt_m=6.0, setpoint_rate_hz=10.0, stream_lead_s=lead)
        pipe = Pipe(1, cfg)
        s = pipe.sessions[0]
        hb = mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)
        pipe._to_vehicle(0, pipe.links[0].pack(hb), 0.0)
        assert pipe.run_until(lambda s=s: s.phase is Phase.STREAMING, 60.0)
        t0 = pipe.engine.now_s
        assert pipe.run_until(lambda s=s: s.ready, 10.0)
        took[lead] = pipe.engine.now_s - t0
        assert any(e == "offboard" for _, e in s.events)
    # the lead, then the mode command's round trip and the heartbeat that reports it
    assert 1.0 <= took[None] < 2.5
    assert 0.15 <= took[0.15] <= took[None] - 0.8
