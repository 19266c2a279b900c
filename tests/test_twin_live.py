"""The twin server live, over UDP on loopback, with the embedded emulator fleet."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from mavswarm.mission import load_mission, parse_mission
from mavswarm.montecarlo import simulate
from mavswarm.twin.server import TwinOptions, run_mission
from mavswarm.twin.tlog import read_tlog
from tests.conftest import free_port, mission_dict, rounds_csv, summary

ROOT = Path(__file__).resolve().parents[1]
FAST = TwinOptions(land_wait_s=90.0)  # outcome-bound: landing from up to 108 m, shared cores


def small_mission(n: int = 6, seed: int = 1, rounds: int = 150, **extra) -> object:
    extra.setdefault("metrics", {})
    extra["metrics"] = {"stop_at_fraction": True, **extra["metrics"]}
    extra["flight"] = {"connect_timeout_s": 10.0, **extra.get("flight", {})}
    return parse_mission(mission_dict(n, seed=seed, rounds=rounds, **extra))


@pytest.mark.timeout(400)  # ~25 s on a quiet machine; the 2 cores are shared
def test_spill_search_mission_converges_live_and_dt_counts_equal_2i(tmp_path):
    mission = load_mission(ROOT / "missions" / "spill_search.yaml")
    n = mission.agents.count
    assert run_mission(mission, tmp_path, progress=False, options=FAST) == 0
    rows = rounds_csv(tmp_path)
    s = summary(tmp_path)
    assert s["complete"] and s["result"]["final"]["within"] >= 0.9
    assert s["result"]["stop_reason"] == "stop criterion"
    for row in rows[1:]:
        assert int(row["live"]) == n
        assert int(row["model_tx"]) == 2 * n
        assert int(row["decision_rx"]) == n and int(row["decision_tx"]) == n
        assert int(row["decision_msgs"]) == int(row["model_tx"])
    t = s["traffic"]
    assert t["decision_msgs"] == t["model_tx"] == 2 * n * (len(rows) - 1)
    assert t["background_msgs"] == t["rx_msgs"] + t["tx_msgs"] - t["decision_msgs"]
    assert not (tmp_path / "INCOMPLETE").exists()
    from mavswarm.plots import redraw  # `mavswarm run` draws after landing; here by hand

    redraw(tmp_path, animation_frames=0)
    assert (tmp_path / "convergence.png").stat().st_size > 1000
    assert len(read_tlog(tmp_path / "mission.tlog")) == t["tlog_frames"]
    assert all(v["phase"] == "done" and v["end_state"] == "landed" for v in s["vehicles"])
    assert s["end_states"] == {"landed": n} and s["lost_ever"] == 0


@pytest.mark.timeout(400)
def test_live_agrees_statistically_with_simulate(tmp_path):
    """Rounds to 90% and final mean distance: live (4 seeds) vs offline (200 runs each).

    The live run with seed s starts where offline run 0 of seed s starts and draws the same PSO
    coefficients; it differs by its own sensor-noise draws (which readings a live run draws
    depends on timing: a live run is one random draw) and the 1 m arrival tolerance.
    Measured offline with only the sensor noise redrawn (300 redraws, run 0's start and PSO
    streams): seeds 11, 12, 14 reach 90 % in exactly run 0's rounds every time, seed 13 is
    noise-sensitive, median 78, p95 92, 1 % above 110, max 154 (1 in 300 beyond 150 rounds).
    Hence a round limit of 300 for both sides (no run is censored; at 150 a live run of seed
    13 failed while offline simply dropped its non-reaching runs) and the median, not the mean,
    over the 4 live seeds (one tail draw of seed 13 moved the mean by 10-20 rounds).
    Tolerances: the median paired difference in rounds-to-90% (live vs offline run 0) is at
    most 5 rounds; the live median over the seeds lies within 25% of the offline 800-run
    median; every live final mean distance lies inside the offline 0.5th-99.5th percentile band
    widened by the arrival tolerance (a live vehicle reports from up to arrival_tolerance_m
    away from its setpoint, which the offline engine reaches exactly).
    """
    live_rounds, sim_rounds, paired = [], [], []
    for seed in (11, 12, 13, 14):
        m = small_mission(n=10, seed=seed, rounds=300)
        out = tmp_path / f"s{seed}"
        assert run_mission(m, out, progress=False, options=FAST) == 0
        res = summary(out)["result"]
        assert res["rounds_to_fraction"] is not None
        live_rounds.append(res["rounds_to_fraction"])
        sim = simulate(m, runs=200, seed=seed)
        paired.append(abs(res["rounds_to_fraction"] - int(sim.rounds_to_target[0])))
        reach = sim.rounds_to_target[sim.rounds_to_target >= 0]
        assert len(reach) > 190
        sim_rounds.extend(reach.tolist())
        final = sim.mean_m[reach, np.flatnonzero(sim.rounds_to_target >= 0)]
        lo, hi = np.percentile(final, [0.5, 99.5])
        tol = m.flight.arrival_tolerance_m
        assert lo - tol <= res["final"]["mean_m"] <= hi + tol
    assert np.median(paired) <= 5, paired
    assert abs(np.median(live_rounds) - np.median(sim_rounds)) <= 0.25 * np.median(sim_rounds)


@pytest.mark.timeout(120)
def test_gcs_monitor_on_forward_port_sees_every_vehicle_position(tmp_path):
    port = free_port()
    monitor = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}")
    seen: dict[int, int] = {}
    stop = threading.Event()

    def watch() -> None:
        while not stop.is_set():
            m = monitor.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=0.2)
            if m is not None:
                seen[m.get_srcSystem()] = seen.get(m.get_srcSystem(), 0) + 1

    th = threading.Thread(target=watch)
    th.start()
    try:
        m = small_mission(n=4, rounds=8, gcs_forward=f"udpout:127.0.0.1:{port}",
                          metrics={"stop_at_fraction": False})
        assert run_mission(m, tmp_path, progress=False, options=FAST) == 0
    finally:
        stop.set()
        th.join(5)
        monitor.close()
    assert sorted(seen) == [1, 2, 3, 4]
    assert min(seen.values()) >= 5
    assert summary(tmp_path)["traffic"]["gcs_forwarded_frames"] > 0


@pytest.mark.timeout(120)
def test_killing_20_percent_mid_mission_still_completes_and_reports_who_when(tmp_path):
    killed = [2, 7]

    def faults(t: int, fleet) -> None:
        if t == 5:
            for i in killed:
                fleet.kill(i)
        if t == 25:
            fleet.revive(killed[1])

    m = small_mission(n=10, rounds=200, metrics={"fraction": 0.8})
    # vehicle 2 never comes back: it cannot be confirmed down, so the run exits 3 naming it
    assert run_mission(m, tmp_path, progress=False,
                       options=TwinOptions(land_wait_s=20.0, on_round=faults)) == 3
    s = summary(tmp_path)
    assert s["result"]["stop_reason"] == "stop criterion"
    assert s["result"]["final"]["within"] >= 0.8 and s["result"]["final"]["live"] == 9
    assert s["not_down"] == [2] and s["vehicles"][2]["end_state"] == "unreachable"
    assert [v["end_state"] for i, v in enumerate(s["vehicles"]) if i != 2] == ["landed"] * 9
    assert s["lost_ever"] == 2 and s["lost_at_end"] == 1
    lost = {e["vehicle"]: e["round"] for e in s["lost"]}
    assert sorted(lost) == killed and all(5 <= r <= 8 for r in lost.values())
    events = [e["event"] for e in s["vehicles"][killed[1]]["events"]]
    assert "lost" in events and "rejoined" in events
    rows = rounds_csv(tmp_path)
    assert min(int(r["live"]) for r in rows) == 8
    rejoined = [e["round"] for e in s["vehicles"][killed[1]]["events"] if e["event"] == "rejoined"]
    assert rejoined and int(rows[-1]["round"]) > rejoined[0] and int(rows[-1]["live"]) == 9


@pytest.mark.timeout(60)
def test_emulator_as_a_thread_of_the_server(tmp_path):
    m = small_mission(n=3, rounds=5, metrics={"stop_at_fraction": False},
                      vehicles={"emulate": {"speed_factor": 30.0}})
    opts = TwinOptions(land_wait_s=20.0, emulator_in_process=True)
    assert run_mission(m, tmp_path, progress=False, options=opts) == 0
    rows = rounds_csv(tmp_path)
    assert len(rows) == 6 and all(r["decision_msgs"] == r["model_tx"] for r in rows[1:])


@pytest.mark.timeout(120)
@pytest.mark.parametrize("scheme", [{"kind": "bs", "k": 2}, {"kind": "d2d", "radius_m": 200.0}])
def test_bs_and_d2d_fly_live_with_the_model_count_reported(tmp_path, scheme):
    n = 6
    m = small_mission(n=n, rounds=6, scheme=scheme, metrics={"stop_at_fraction": False})
    assert run_mission(m, tmp_path, progress=False, options=FAST) == 0
    rows = rounds_csv(tmp_path)[1:]
    assert len(rows) == 6
    traj = np.loadtxt(tmp_path / "trajectories.csv", delimiter=",", skiprows=1,
                      usecols=(0, 1, 3, 4, 7))
    for r in rows:
        assert int(r["decision_tx"]) == int(r["decision_rx"]) == n  # the MAVLink link
        if scheme["kind"] == "bs":
            assert int(r["model_tx"]) == 4 * scheme["k"] * n  # the scheme's radio model
        else:  # 2 per inquiry, every present agent of the round before to each within r
            prev = traj[traj[:, 0] == int(r["round"]) - 1]
            xy, present = prev[:, 2:4], prev[:, 4] > 0
            d = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1))
            pairs = (d <= scheme["radius_m"]) & present[:, None] & present[None, :]
            np.fill_diagonal(pairs, False)
            assert int(r["model_tx"]) == 2 * int(pairs.sum()) > 0


@pytest.mark.timeout(180)
def test_speed_factor_mode_rounds_take_the_flights_simulated_time(tmp_path):
    """Real time x speed factor (lockstep: false), the emulator in its own process: every
    round gets every report (DT's 2I), and a round lasts about the flight, in the vehicles'
    simulated time: a <= 5 m move at 5 m/s plus a settled reading at 5 Hz is ~1.5 s. A fleet
    short of CPU that caught up in long batches left the setpoints unread for up to 0.5 s
    of wall time (10 s of simulated time at 20x), and rounds took 10-20 s of it."""
    n = 3
    m = small_mission(n=n, rounds=10, metrics={"stop_at_fraction": False},
                      vehicles={"emulate": {"speed_factor": 20.0, "lockstep": False}})
    assert not m.vehicles.emulate.coupled
    assert run_mission(m, tmp_path, progress=False, options=FAST) == 0
    rows = rounds_csv(tmp_path)
    assert len(rows) == 11
    for r in rows[1:]:
        assert int(r["reports"]) == n and int(r["timed_out"]) == 0
        assert int(r["decision_msgs"]) == int(r["model_tx"]) == 2 * n
    sim = np.diff([float(r["vehicle_time_s"]) for r in rows[1:]])
    assert np.all(sim > 0)
    assert float(np.median(sim)) < 6.0, sim  # 1.5 s here at load 9; 16 s before the fix
    assert summary(tmp_path)["end_states"] == {"landed": n}
