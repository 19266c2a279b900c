"""The whole `mavswarm experiment d2d-vs-bs` command (300 runs, JIT cache warm) against its
own simulations run bare, measured in the same run, plus the sweep cost model per cell.

    python bench/bench_experiment.py               # 300 runs, 3 repeats, ~2-4 min
    python bench/bench_experiment.py --runs 30 --repeat 1    # a quick look

Baseline: the experiment's 11 cells (`missions/sweeps/d2d-vs-bs.yaml`), each simulated once
with all its runs in one fresh process (numba's threads over runs, no Dask, no files, no
plots): what the command would cost if everything around the simulations were free. The
command runs as a user runs it (`python -m mavswarm experiment ... --quiet`, a fresh process:
interpreter start, imports, JIT cache load, Dask, tables, plots). Printed: both wall times,
their ratio (command / bare: 1.0 = no overhead), the command's phases from its sweep.json,
and CPU seconds (the machine is shared: the load average is printed; trust same-run
ratios). `--model`: each cell once more in one thread, measured CPU s vs `units.run_seconds`.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NAME = "d2d-vs-bs"
TARGET_S = 5.0


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def bare(runs: int, serial: bool) -> dict:
    """In this process: every cell's runs in one `simulate` call; wall and CPU per cell."""
    import numba

    from mavswarm.experiments import sweep_file
    from mavswarm.montecarlo import simulate
    from mavswarm.sweeps.spec import load_sweep
    from mavswarm.sweeps.units import fixed_seconds, run_seconds

    if serial:
        numba.set_num_threads(1)
    sw = load_sweep(sweep_file(NAME), runs=runs)
    for c in sw.cells:  # load the JIT cache of every kernel first (not timed)
        simulate(c.mission, runs=2, seed=c.mission.seed)
    cells = []
    t0, c0 = time.perf_counter(), time.process_time()
    for c in sw.cells:
        t, cpu = time.perf_counter(), time.process_time()
        simulate(c.mission, runs=sw.runs, seed=c.mission.seed)
        cells.append({"label": c.label, "wall_s": time.perf_counter() - t,
                      "cpu_s": time.process_time() - cpu,
                      "model_s": run_seconds(c.mission) * sw.runs + fixed_seconds(c.mission)})
    return {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
            "cells": cells}


def _worker(mode: str, runs: int) -> dict:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", mode, "--runs", str(runs)]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, check=False)
    if r.returncode != 0:
        raise RuntimeError(f"worker {mode} failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def command(runs: int, out: Path) -> dict:
    """`python -m mavswarm experiment NAME --runs RUNS --out OUT --quiet` in a fresh process:
    wall, CPU (user + system of the child) and the phases its sweep.json records."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "mavswarm", "experiment", NAME, "--runs",
                        str(runs), "--out", str(out), "--quiet"], capture_output=True,
                       text=True, cwd=ROOT, check=False)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if r.returncode != 0:
        raise RuntimeError(f"mavswarm experiment failed:\n{r.stderr[-3000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    timing = json.loads((out / "sweep.json").read_text())["timing"]
    return {"wall_s": wall, "cpu_s": cpu, "timing": timing}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=300)
    ap.add_argument("--repeat", type=int, default=3, help="measure both this many times")
    ap.add_argument("--model", action="store_true", help="also each cell in one thread: "
                    "measured CPU s vs the cost model")
    ap.add_argument("--worker", choices=("bare", "serial"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        sys.path.insert(0, str(ROOT))
        print(json.dumps(bare(args.runs, serial=args.worker == "serial")))
        return
    print(f"# bench_experiment {time.strftime('%Y-%m-%d %H:%M')}, {os.cpu_count()} CPUs, load "
          f"average {_load()} at start; {NAME}, {args.runs} runs per cell", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        command(2, Path(tmp) / "warm")  # JIT cache warm, files cached: not timed
        ratios, walls = [], []
        for i in range(args.repeat):
            b = _worker("bare", args.runs)
            c = command(args.runs, Path(tmp) / f"run{i}")
            ratio = c["wall_s"] / b["wall_s"]
            ratios.append(ratio)
            walls.append(c["wall_s"])
            t = c["timing"]
            phases = (f"start+imports+JIT load {c['wall_s'] - t['wall_s'] - t['plots_s']:.2f}, "
                      f"setup {t['setup_s']:.2f}, {t['cluster']} units {t['compute_s']:.2f}, "
                      f"tables {t['tables_s']:.2f}, plots {t['plots_s']:.2f}")
            print(f"repeat {i + 1}: command {c['wall_s']:.2f} s wall (CPU {c['cpu_s']:.1f} s; "
                  f"{phases}) | bare simulations {b['wall_s']:.2f} s wall (CPU "
                  f"{b['cpu_s']:.1f} s) | ratio command/bare {ratio:.2f} | load {_load()}",
                  flush=True)
    print(f"command wall: min {min(walls):.2f} s, median {statistics.median(walls):.2f} s, max "
          f"{max(walls):.2f} s (target < {TARGET_S:g} s: "
          f"{'met' if statistics.median(walls) < TARGET_S else 'NOT met'}); ratio command/bare "
          f"median {statistics.median(ratios):.2f} (min {min(ratios):.2f}, "
          f"max {max(ratios):.2f})")
    if args.model:
        s = _worker("serial", args.runs)
        print(f"cost model vs one thread (CPU s; load {_load()}):")
        for cell in s["cells"]:
            print(f"  {cell['label']:40s} measured {cell['cpu_s']:6.2f}  model "
                  f"{cell['model_s']:6.2f}  model/measured {cell['model_s'] / cell['cpu_s']:.2f}")
        tot_m = sum(x["model_s"] for x in s["cells"])
        print(f"  {'all cells':40s} measured {s['cpu_s']:6.2f}  model {tot_m:6.2f}  "
              f"model/measured {tot_m / s['cpu_s']:.2f}")
    print(f"# load average at the end {_load()}")


if __name__ == "__main__":
    main()
