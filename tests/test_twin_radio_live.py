"""Live DT over the radio on the real MAVLink frames (embedded emulator, UDP on loopback),
beside the offline model: lossy links repaired by the streams, 200 ms latency with jitter."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from mavswarm.mission import parse_mission
from mavswarm.montecarlo import simulate
from mavswarm.twin.server import TwinOptions, run_mission

OPTS = TwinOptions(land_wait_s=90.0)


def radio_mission(loss: float, seed: int = 1, agents: int = 6, retries: int = 1,
                  latency_ms: float = 0.0, jitter_ms: float = 0.0, rounds: int = 120):
    """A small DT mission (200 m square, spill off-centre: ~23 rounds to 90 % lossless) whose
    live links carry `loss`, `latency_ms`, `jitter_ms`; `retries` is the offline model's."""
    return parse_mission({
        "name": "radio-dt", "seed": seed, "rounds": rounds, "agents": {"count": agents},
        "map": {"width_m": 200.0, "height_m": 200.0}, "spill": {"x_m": 120.0, "y_m": 100.0},
        "metrics": {"stop_at_fraction": True},
        "scheme": {"kind": "dt", "channel": {"loss": loss, "retries": retries,
                                             "latency_ms": latency_ms,
                                             "jitter_ms": jitter_ms}},
        "flight": {"takeoff_alt_m": 4.0, "altitude_step_m": 1.0, "round_timeout_s": 10.0,
                   "heartbeat_timeout_s": 5.0, "connect_timeout_s": 20.0},
        "vehicles": {"emulate": {"speed_factor": 30.0, "lockstep": True}},
    })


def flown(out: Path) -> tuple[dict, list[dict]]:
    s = json.loads((out / "summary.json").read_text())
    with open(out / "rounds.csv") as fh:
        rows = [{k: float(v) if v not in ("",) else None for k, v in r.items()}
                for r in csv.DictReader(fh)]
    return s, rows[1:]


@pytest.mark.timeout(900)  # ~100 s on a quiet machine; minutes when the 2 cores are shared
def test_live_dt_at_loss_04_agrees_with_the_offline_model_that_retries_each_leg(tmp_path):
    """At loss 0.4 per frame both ways, the live swarm converges as the offline model with
    retries: 5 (P(leg lost) = 1 %), not as the plain channel (a leg lost for the round).

    Why: setpoints are re-streamed at 10 Hz and readings stream at 5 Hz, so a lost frame is
    repaired by the next one within the round. Checked: (1) live rounds to 90 % within the
    offline retries-5 band [p1, p99] + 3 rounds, and at least 10 rounds below the plain
    model's 5th percentile (47 rounds for this mission; live ~27); (2) decision tries per leg
    up and down within 0.35 of the geometric 1 / (1 - 0.4) = 1.667 (about 4 standard errors
    for ~150 legs), i.e. every try is counted, and the live decision frames per round within
    20 % of the retries-5 model's transmissions per round; (3) accounting: each round every
    delivered uplink decision frame is a report, sent = delivered + lost on every column.
    """
    loss = 0.4
    m = radio_mission(loss)
    out = tmp_path / "run"
    assert run_mission(m, out, progress=False, options=OPTS) == 0
    s, rows = flown(out)
    reached = s["result"]["rounds_to_fraction"]
    assert reached is not None
    assert s["traffic"]["radio"]["impairment"]["loss"] == loss

    redundant = simulate(radio_mission(loss, retries=5), runs=400, seed=m.seed)
    plain = simulate(m, runs=400, seed=m.seed)
    r5 = redundant.rounds_to_target[redundant.rounds_to_target >= 0]
    r1 = plain.rounds_to_target[plain.rounds_to_target >= 0]
    lo, hi = np.percentile(r5, [1, 99])
    assert lo - 3 <= reached <= hi + 3, (reached, lo, hi)
    assert reached <= np.percentile(r1, 5) - 10, (reached, np.percentile(r1, 5))

    legs = {d: sum(r[f"{d}_decision_delivered"] for r in rows) for d in ("up", "down")}
    for d in ("up", "down"):
        tries = sum(r[f"{d}_decision_sent"] for r in rows) / legs[d]
        assert abs(tries - 1 / (1 - loss)) <= 0.35, (d, tries)
    live_dec = np.mean([r["decision_msgs"] for r in rows])
    last = redundant.last_round
    model_tx = redundant.tx[1:].sum() / last.sum()
    assert abs(live_dec - model_tx) <= 0.2 * model_tx, (live_dec, model_tx)
    n = len(s["vehicles"])
    for r in rows:
        # a delivered decision frame is one the twin made its report from: every report used
        # came in one; a report made by a vehicle that is lost at the round's end is not used
        out = n - r["live"]
        assert r["reports"] <= r["up_decision_delivered"] <= r["reports"] + out, (r, out)
        assert r["decision_msgs"] == r["up_decision_sent"] + r["down_decision_sent"]
        for d in ("up", "down"):
            for c in ("decision", "background"):
                assert r[f"{d}_{c}_sent"] == r[f"{d}_{c}_delivered"] + r[f"{d}_{c}_lost"]
    lost = sum(r["up_background_lost"] for r in rows)
    sent = sum(r["up_background_sent"] for r in rows)
    assert abs(lost / sent - loss) <= 0.03  # thousands of telemetry frames: the loss rate
    assert all(v["end_state"] == "landed" for v in s["vehicles"])


@pytest.mark.timeout(900)
def test_live_dt_with_200_ms_latency_and_jitter_still_converges(tmp_path):
    """200 ms +- 50 ms each way on every frame (frames may overtake each other): the swarm
    still reaches 90 % and lands; every round took at least the round trip (2 x 150 ms), so
    the delay was really on the wire."""
    m = radio_mission(0.0, latency_ms=200.0, jitter_ms=50.0)
    out = tmp_path / "run"
    assert run_mission(m, out, progress=False, options=OPTS) == 0
    s, rows = flown(out)
    assert s["result"]["rounds_to_fraction"] is not None
    assert s["result"]["stop_reason"] == "stop criterion"
    walls = [r["wall_s"] for r in rows]
    assert min(np.diff(walls)) >= 0.3
    assert all(r["up_decision_lost"] == r["down_decision_lost"] == 0 for r in rows)
    assert all(v["end_state"] == "landed" for v in s["vehicles"])


@pytest.mark.timeout(600)
def test_bs_keeps_its_core_channel_and_the_companion_link_carries_vehicles_link(tmp_path):
    """bs: the core models the UAV exchange with its own channel (loss 0.3: still 4 model
    transmissions per inquiry, lost or not), and the vehicle links carry `vehicles.link`
    (loss 0.2, 20 ms): the radio counts and loses their frames."""
    m = parse_mission({
        "name": "radio-bs", "seed": 3, "rounds": 6, "agents": {"count": 4},
        "scheme": {"kind": "bs", "k": 1, "channel": {"loss": 0.3}},
        "flight": {"takeoff_alt_m": 4.0, "altitude_step_m": 1.0, "round_timeout_s": 10.0,
                   "heartbeat_timeout_s": 5.0, "connect_timeout_s": 20.0},
        "vehicles": {"emulate": {"speed_factor": 30.0, "lockstep": True},
                     "link": {"loss": 0.2, "latency_ms": 20.0}},
    })
    out = tmp_path / "run"
    assert run_mission(m, out, progress=False, options=OPTS) == 0
    s, rows = flown(out)
    radio = s["traffic"]["radio"]
    assert radio["from"] == "vehicles.link" and radio["impairment"]["loss"] == 0.2
    assert radio["impairment"]["latency_ms"] == pytest.approx(20.0)
    assert len(rows) == 6 and all(r["model_tx"] == 4 * 4 for r in rows)
    # the whole run's frames (start-up and landing included: the lockstep's rounds are short)
    frames = radio["frames"]
    sent = sum(frames[f"{d}_{c}_sent"] for d in ("up", "down") for c in ("decision", "background"))
    lost = sum(frames[f"{d}_{c}_lost"] for d in ("up", "down") for c in ("decision", "background"))
    assert sent > 400 and abs(lost / sent - 0.2) <= 0.06  # >= 3.6 standard errors
    assert all(v["radio"]["up_background_sent"] > 0 for v in s["vehicles"])
    assert s["session_errors"] == {"count": 0, "last": None}
