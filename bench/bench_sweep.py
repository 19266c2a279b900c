"""Sweep speed: a 36-cell sweep on a LocalCluster vs the same cells one after another in one
process (the ratio is measured in the same run), Dask's scheduling overhead per unit, and a
large sweep (cells x runs).

    python bench/bench_sweep.py                   # 36 cells x 100 runs x 300 rounds
    python bench/bench_sweep.py --runs 20 --rounds 100 --large-cells 0   # a quick look

The 36 cells are missions/sweeps/bench36.yaml (dt / bs / d2d x 20 / 50 / 200 agents x loss
0 / 0.1 / 0.2 / 0.4). The machine may be shared: the load average is printed with the figures.
"""

from __future__ import annotations

import argparse
import logging
import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from distributed import Client, LocalCluster

from mavswarm.montecarlo import simulate
from mavswarm.sweeps.engine import sweep
from mavswarm.sweeps.spec import load_sweep, parse_sweep

ROOT = Path(__file__).resolve().parents[1]


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def _busy_s(stream: list[dict]) -> tuple[float, int, float]:
    """Seconds workers spent computing units (from Dask's task stream), how many units, and
    the span from the first unit's start to the last one's end."""
    total, n, lo, hi = 0.0, 0, float("inf"), 0.0
    for t in stream:
        if "mavswarm-unit" not in str(t.get("key")):
            continue
        for s in t.get("startstops", ()):
            if s["action"] == "compute":
                total += s["stop"] - s["start"]
                n += 1
                lo, hi = min(lo, s["start"]), max(hi, s["stop"])
    return total, n, hi - lo


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--rounds", type=int, default=300)
    ap.add_argument("--workers", type=int, default=len(os.sched_getaffinity(0)))
    ap.add_argument("--tiny-units", type=int, default=400)
    ap.add_argument("--large-cells", type=int, default=1000)
    ap.add_argument("--large-runs", type=int, default=20)
    args = ap.parse_args()

    sw = load_sweep(ROOT / "missions" / "sweeps" / "bench36.yaml", runs=args.runs)
    sw = replace(sw, cells=tuple(replace(c, mission=replace(c.mission, rounds=args.rounds))
                                 for c in sw.cells))
    print(f"36-cell sweep: {len(sw.cells)} cells x {sw.runs} runs x {args.rounds} rounds; "
          f"{args.workers} workers; load average {_load()} at start")

    t0, c0 = time.perf_counter(), time.process_time()
    seq = {}
    for c in sw.cells:
        res = simulate(c.mission, runs=sw.runs, seed=c.mission.seed)
        seq[c.index] = res.mean_m[-1]
    t_seq, cpu_seq = time.perf_counter() - t0, time.process_time() - c0
    print(f"  sequential, one process, one batch per cell: {t_seq:8.1f} s  (CPU {cpu_seq:.1f} s; "
          f"load {_load()})")

    t0 = time.perf_counter()
    with LocalCluster(n_workers=args.workers, threads_per_worker=1, host="127.0.0.1",
                      dashboard_address=":0", scheduler_kwargs={"dashboard": False},
                      silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        client.run(lambda: __import__("mavswarm.sweeps.units"))  # warm the workers' imports
        t_start = time.perf_counter() - t0
        with tempfile.TemporaryDirectory() as tmp:
            from distributed import get_task_stream

            with get_task_stream(client) as ts:
                cpu0 = client.run(time.process_time)
                t1, c1 = time.perf_counter(), time.process_time()
                r = sweep(sw, Path(tmp) / "s", client=client, progress=False, plots=False)
                t_sw, cpu_client = time.perf_counter() - t1, time.process_time() - c1
                cpu_w = {w: t - cpu0[w] for w, t in client.run(time.process_time).items()}
            busy, n_units, _ = _busy_s(ts.data)
            _check_same(Path(tmp) / "s", seq)
        print(f"  LocalCluster ({args.workers} workers), {r.units} units:      {t_sw:8.1f} s  "
              f"(+{t_start:.1f} s cluster start; load {_load()})")
        print(f"  ratio sequential / sweep:                       {t_seq / t_sw:8.2f} x  "
              f"(with cluster start: {t_seq / (t_sw + t_start):.2f} x)")
        print(f"  worker compute in units: {busy:.1f} s over {n_units} units; workers busy "
              f"{busy / (t_sw * args.workers):.0%} of the sweep's wall time")
        worst = max(cpu_w.values())
        print(f"  CPU: workers {' + '.join(f'{v:.1f}' for v in cpu_w.values())} s, client "
              f"{cpu_client:.1f} s vs sequential {cpu_seq:.1f} s: the sweep spends "
              f"{sum(cpu_w.values()) / cpu_seq:.2f}x the CPU; on {args.workers} idle cores it "
              f"would take ~{max(worst, cpu_client):.1f} s: speed-up ~"
              f"{cpu_seq / max(worst, cpu_client):.2f} x")

        tiny = parse_sweep({"name": "tiny", "mission": {"rounds": 1, "agents": {"count": 2}},
                            "runs": args.tiny_units, "unit_runs": 1, "seed": 0})
        with tempfile.TemporaryDirectory() as tmp, get_task_stream(client) as ts:
            t1 = time.perf_counter()
            sweep(tiny, Path(tmp) / "t", client=client, progress=False, plots=False)
            t_tiny = time.perf_counter() - t1
        busy_t, n_t, span = _busy_s(ts.data)
        per_unit = (span * args.workers - busy_t) / n_t
        print(f"  scheduling overhead: {n_t} one-run units streamed in {span:.2f} s "
              f"(sweep call {t_tiny:.2f} s): "
              f"{per_unit * 1e3:.1f} ms per unit per worker beyond its compute "
              f"({busy_t / n_t * 1e3:.2f} ms)")
        print(f"  -> Dask overhead in the 36-cell sweep: {n_units} units x "
              f"{per_unit * 1e3:.1f} ms = {n_units * per_unit:.2f} s = "
              f"{n_units * per_unit / busy:.2%} of the work")

        if args.large_cells:
            side = round(args.large_cells ** (1 / 3))
            big = parse_sweep({
                "name": "large", "mission": {"rounds": 30, "metrics": {"stop_at_fraction": False}},
                "runs": args.large_runs, "seed": 0,
                "grid": {"agents.count": [5 + 3 * i for i in range(side)],
                         "scheme.channel.loss": [round(0.05 * i, 2) for i in range(side)],
                         "pso.v_max_m": [2.0 + 0.5 * i for i in range(side)]}})
            with tempfile.TemporaryDirectory() as tmp:
                t1 = time.perf_counter()
                rb = sweep(big, Path(tmp) / "b", client=client, progress=False, plots=False)
                t_big = time.perf_counter() - t1
            print(f"  large sweep: {len(big.cells)} cells x {big.runs} runs = "
                  f"{len(big.cells) * big.runs} runs (30 rounds) in {rb.units} units: "
                  f"{t_big:.1f} s (load {_load()})")


def _check_same(folder: Path, seq: dict[int, np.ndarray]) -> None:
    import csv

    with (folder / "runs.csv").open() as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        assert float(r["final_mean_distance_m"]) == seq[int(r["cell"])][int(r["run"])], r
    print(f"  the sweep's {len(rows)} per-run rows equal the sequential runs")


if __name__ == "__main__":
    main()
