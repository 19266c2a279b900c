"""A big embedded fleet: paced start-up, the fleet-wide setpoint re-stream budget, and every
round answered in full (issue 7, item 10: start-up at scale)."""

from __future__ import annotations

import pytest

from mavswarm.mission import parse_mission
from mavswarm.twin.server import (
    PX4_MIN_SETPOINT_HZ,
    SETPOINT_BUDGET_MSGS_S,
    TwinOptions,
    restream_rate_hz,
    run_mission,
)
from tests.conftest import mission_dict, rounds_csv, summary


@pytest.mark.parametrize(("count", "rate", "want"), [
    (50, 10.0, 10.0),  # small fleets keep the mission's rate
    (400, 10.0, SETPOINT_BUDGET_MSGS_S / 400),  # 5 Hz: the fleet stays within the budget
    (1000, 10.0, PX4_MIN_SETPOINT_HZ),  # never below what keeps PX4 in OFFBOARD
    (1000, 2.0, 2.0),  # nor above the mission's own rate
])
def test_setpoint_restream_rate_is_budgeted_over_the_fleet(count, rate, want):
    m = parse_mission({"agents": {"count": count}, "flight": {"setpoint_rate_hz": rate}})
    assert restream_rate_hz(m) == pytest.approx(want)


@pytest.mark.timeout(600)
def test_three_hundred_embedded_vehicles_come_up_fly_every_round_in_full_and_land(tmp_path):
    """300 vehicles under the coupled lockstep (the embedded default): all ready, each of the
    3 rounds answered by all 300 (no round timed out: a busy server is not buried in re-asked
    jumps), all landed and disarmed, exit 0."""
    n = 300
    m = parse_mission(mission_dict(
        n, rounds=3, scheme={"kind": "dt"},
        flight={"altitude_layers": 30, "heartbeat_timeout_s": 3.0, "connect_timeout_s": 60.0,
                "round_timeout_s": 30.0}))
    code = run_mission(m, tmp_path, progress=False, options=TwinOptions(land_wait_s=180.0))
    s = summary(tmp_path)
    assert code == 0, s["message"]
    assert s["end_states"] == {"landed": n}
    rows = rounds_csv(tmp_path)
    assert [int(r["round"]) for r in rows] == [0, 1, 2, 3]
    assert all(int(r["reports"]) == n and r["timed_out"] == "0" for r in rows)
    assert all(int(r["model_tx"]) == 2 * n for r in rows[1:])  # DT: 2I every round
