"""Rounds per second of a live DT mission (twin server + emulator fleet, both on this machine)
against `mavswarm simulate` of the same mission (runs = 1) in the same run.

    python bench/bench_twin.py                      # 50, 200, 1000 vehicles, lockstep
    python bench/bench_twin.py --counts 50 --rounds 100 --speed-factors lockstep 50

The live figure counts only the rounds (from round 1 to the last), not start-up and landing;
start-up and total wall times are printed beside it. The mission is missions/spill_search.yaml
with the vehicle count changed, no stop criterion (a fixed number of rounds), every vehicle
at one altitude (emulated vehicles do not collide) and the emulator at its fastest setting.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mavswarm.mission import parse_mission  # noqa: E402
from mavswarm.montecarlo import simulate  # noqa: E402
from mavswarm.twin.server import TwinOptions, run_mission  # noqa: E402

DEFAULT_ROUNDS = {50: 100, 200: 40, 1000: 12}
# lockstep lets the emulator outrun the server once the fleet is large (the telemetry backlog
# then stretches every round), so the fastest *useful* speed factor is found by a sweep
SWEEP = {50: ["lockstep", "50", "25"], 200: ["lockstep", "30", "15", "8"],
         1000: ["10", "6", "3"]}
TELEMETRY_HZ = {1000: 1.0}  # default 2 Hz; fewer messages per round pay off for big fleets


def bench_mission(count: int, rounds: int, speed_factor: float | None, setpoint_hz: float):
    """spill_search.yaml resized to `count` vehicles, fixed `rounds`, emulator speed."""
    data = yaml.safe_load((ROOT / "missions" / "spill_search.yaml").read_text())
    data["agents"] = {"count": count}
    data["rounds"] = rounds
    data["metrics"]["stop_at_fraction"] = False
    data["flight"].update(takeoff_alt_m=5.0, altitude_step_m=0.0, setpoint_rate_hz=setpoint_hz,
                          round_timeout_s=30.0, connect_timeout_s=60.0)
    lockstep = speed_factor is None
    data["vehicles"] = {"emulate": {"speed_factor": speed_factor or 1.0, "lockstep": lockstep}}
    return parse_mission(data)


def live_rate(mission, telemetry_hz: float) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        t0 = time.perf_counter()
        code = run_mission(mission, out, progress=False,
                           options=TwinOptions(telemetry_hz=telemetry_hz, land_wait_s=60.0,
                                               startup_timeout_s=600.0))
        total = time.perf_counter() - t0
        with open(out / "rounds.csv") as fh:
            rows = list(csv.DictReader(fh))
        summary = json.loads((out / "summary.json").read_text())
    if len(rows) < 3:
        return {"exit": code, "rounds": 0, "rounds_per_s": 0.0, "startup_s": float("nan"),
                "total_s": total, "sim_s_per_round": 0.0, "rx_msgs_per_round": 0.0,
                "dt_counts_ok": False, "stale": 0, "final_within": None}
    flown = len(rows) - 2  # rows 1..T; the rate spans round 1's end to round T's end
    span = float(rows[-1]["wall_s"]) - float(rows[1]["wall_s"])
    sim_s = float(rows[-1]["vehicle_time_s"]) - float(rows[1]["vehicle_time_s"])
    rx = sum(int(r["rx_msgs"]) for r in rows[2:])
    return {"exit": code, "rounds": flown, "rounds_per_s": flown / span if span > 0 else 0.0,
            "startup_s": float(rows[0]["wall_s"]), "total_s": total,
            "sim_s_per_round": sim_s / flown if flown else 0.0,
            "rx_msgs_per_round": rx / flown if flown else 0.0,
            "dt_counts_ok": all(int(r["decision_msgs"]) == int(r["model_tx"]) for r in rows[1:]),
            "stale": sum(int(r["stale"]) for r in rows[1:]),
            "final_within": summary["result"]["final"].get("within")}


def sim_rate(mission) -> float:
    simulate(mission, runs=1, seed=mission.seed)  # warm-up (imports, caches)
    t0 = time.perf_counter()
    reps = 0
    while time.perf_counter() - t0 < 1.0:
        simulate(mission, runs=1, seed=mission.seed)
        reps += 1
    return reps * mission.rounds / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--counts", type=int, nargs="+", default=[50, 200, 1000])
    p.add_argument("--rounds", type=int, default=None, help="rounds per live run")
    p.add_argument("--speed-factors", nargs="+", default=None,
                   help="emulator speed factors to try, 'lockstep' = as fast as the CPU allows "
                        "(default per count: see SWEEP); the best is the figure to quote")
    p.add_argument("--telemetry-hz", type=float, default=None,
                   help="GLOBAL_POSITION_INT and CHEM rate asked of each vehicle (sim time; "
                        "default 2, 1 for 1000 vehicles)")
    p.add_argument("--setpoint-hz", type=float, default=2.0, help="setpoint re-stream rate")
    args = p.parse_args(argv)
    print(f"{'vehicles':>8} {'speed':>8} {'live r/s':>9} {'simulate r/s':>13} {'ratio':>8} "
          f"{'sim s/rnd':>9} {'rx/rnd':>8} {'startup s':>9} {'total s':>8} dt==2I")
    for n in args.counts:
        best = None
        for factor in args.speed_factors or SWEEP.get(n, ["lockstep", "20", "5"]):
            speed = None if factor == "lockstep" else float(factor)
            m = bench_mission(n, args.rounds or DEFAULT_ROUNDS.get(n, 20), speed,
                              args.setpoint_hz)
            live = live_rate(m, args.telemetry_hz or TELEMETRY_HZ.get(n, 2.0))
            offline = sim_rate(m)
            line = _line(n, factor, live, offline)
            print(line, flush=True)
            if best is None or live["rounds_per_s"] > best[0]:
                best = (live["rounds_per_s"], line)
        print(f"best: {best[1]}", flush=True)
    return 0


def _line(n: int, factor: str, live: dict, offline: float) -> str:
    return (f"{n:8d} {factor:>8} {live['rounds_per_s']:9.2f} {offline:13.0f} "
            f"{live['rounds_per_s'] / offline:8.5f} {live['sim_s_per_round']:9.2f} "
            f"{live['rx_msgs_per_round']:8.0f} {live['startup_s']:9.1f} "
            f"{live['total_s']:8.1f} {live['dt_counts_ok']} (exit {live['exit']}, "
            f"stale {live['stale']})")


if __name__ == "__main__":
    sys.exit(main())
