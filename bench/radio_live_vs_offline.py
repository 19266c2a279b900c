"""Live DT over a lossy radio beside the offline model at the same loss.

    python bench/radio_live_vs_offline.py [--loss 0.2 0.4] [--agents 6] [--seeds 1]
        [--retries 5] [--latency-ms 0] [--runs 400] [--keep DIR]

For each loss: one live run per seed on the embedded emulator (the radio on the real MAVLink
frames, `mavswarm.twin.radio`) and `simulate` of the same mission with `retries: 1` (the
plain channel: a lost leg is lost for the round) and `retries: K`. Prints rounds to the
target fraction, and per round the frames sent / delivered / lost on the wire, decision and
background, beside the offline model's transmissions. Live runs fly in wall-clock time on a
shared machine: each takes minutes under load.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mavswarm.montecarlo import simulate  # noqa: E402
from mavswarm.twin.server import TwinOptions, run_mission  # noqa: E402
from tests.test_twin_radio_live import radio_mission  # noqa: E402 (the mission the test flies)


def live(mission, out: Path) -> dict:
    """Fly `mission` live; rounds to the target and the wire's frames per round."""
    t0 = time.monotonic()
    code = run_mission(mission, out, progress=False, options=TwinOptions(land_wait_s=90.0))
    s = json.loads((out / "summary.json").read_text())
    with open(out / "rounds.csv") as fh:
        rows = [r for r in csv.DictReader(fh) if int(r["round"]) > 0]
    for r in rows:  # a clean wire has no radio columns: count its decision frames as such
        if r["up_decision_sent"] == "":
            r.update(up_decision_sent=r["decision_rx"], up_decision_delivered=r["decision_rx"],
                     down_decision_sent=r["decision_tx"],
                     down_decision_delivered=r["decision_tx"])
    cols = [c for c in rows[0] if c.startswith(("up_", "down_")) and rows[0][c] != ""] \
        if rows else []
    per_round = {c: float(np.mean([int(r[c]) for r in rows])) for c in cols}
    legs_up = sum(int(r["up_decision_delivered"]) for r in rows)
    legs_down = sum(int(r["down_decision_delivered"]) for r in rows)
    return {
        "exit": code, "wall_s": time.monotonic() - t0, "rounds": s["result"]["rounds"],
        "reached": s["result"]["rounds_to_fraction"], "per_round": per_round,
        "tries_per_leg_up": sum(int(r["up_decision_sent"]) for r in rows) / max(1, legs_up),
        "tries_per_leg_down": sum(int(r["down_decision_sent"]) for r in rows) / max(1, legs_down),
        "stale_share": sum(int(r["stale"]) for r in rows) / max(1, sum(int(r["live"])
                                                                       for r in rows)),
        "model_tx_per_round": float(np.mean([int(r["model_tx"]) for r in rows])) if rows else 0,
        "lost_ever": s["lost_ever"],
    }


def offline(mission, runs: int) -> dict:
    """`simulate` the mission: rounds to the target (run 0 paired with the live run)."""
    sim = simulate(mission, runs=runs, seed=mission.seed)
    r = sim.rounds_to_target
    ok = r[r >= 0]
    last = sim.last_round if sim.last_round is not None else np.full(runs, mission.rounds)
    tx_round = float(sim.tx[1:].sum() / max(1, int(np.sum(last))))
    return {"run0": int(r[0]), "median": float(np.median(ok)), "p5": float(np.percentile(ok, 5)),
            "p95": float(np.percentile(ok, 95)), "reached": f"{len(ok)}/{runs}",
            "tx_per_round": tx_round}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--loss", type=float, nargs="+", default=[0.2, 0.4])
    ap.add_argument("--agents", type=int, default=6)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1])
    ap.add_argument("--retries", type=int, default=5)
    ap.add_argument("--latency-ms", type=float, default=0.0)
    ap.add_argument("--runs", type=int, default=400)
    ap.add_argument("--keep", help="keep each live run folder under this folder")
    a = ap.parse_args()
    for loss in a.loss:
        for seed in a.seeds:
            m = radio_mission(loss, seed, a.agents, latency_ms=a.latency_ms)
            if a.keep:
                lv = live(m, Path(a.keep) / f"loss{loss}_seed{seed}")
            else:
                with tempfile.TemporaryDirectory() as tmp:
                    lv = live(m, Path(tmp) / "run")
            plain = offline(m, a.runs)
            redundant = offline(radio_mission(loss, seed, a.agents, retries=a.retries), a.runs)
            print(f"loss {loss} seed {seed} ({a.agents} vehicles, latency {a.latency_ms:g} ms): "
                  f"live exit {lv['exit']}, {lv['rounds']} rounds in {lv['wall_s']:.0f} s, "
                  f"reached the target in round {lv['reached']}; stale share "
                  f"{lv['stale_share']:.3f}; vehicles ever lost {lv['lost_ever']}")
            dec = lv["per_round"].get("up_decision_sent", 0) + lv["per_round"].get(
                "down_decision_sent", 0)
            print(f"  live decision frames per round {dec:.2f} (model tx "
                  f"{lv['model_tx_per_round']:.2f})")
            print(f"  live tries per leg: up {lv['tries_per_leg_up']:.3f}, down "
                  f"{lv['tries_per_leg_down']:.3f} (geometric: {1 / (1 - loss):.3f})")
            print("  live frames per round: " + ", ".join(
                f"{k} {v:.1f}" for k, v in lv["per_round"].items()))
            for name, o in (("retries 1", plain), (f"retries {a.retries}", redundant)):
                print(f"  offline {name}: run 0 {o['run0']}, median {o['median']:g} "
                      f"[p5 {o['p5']:g}, p95 {o['p95']:g}] ({o['reached']} reached), "
                      f"{o['tx_per_round']:.2f} tx per round")
            sys.stdout.flush()


if __name__ == "__main__":
    main()
