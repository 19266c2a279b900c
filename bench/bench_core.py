"""Offline engine speed: agent-rounds per second of the compiled engine, each as a ratio
against today's numpy engine (commit e1b42df, extracted with `git archive` into a temporary
folder and imported from there) measured in the same run, plus peak memory.

    python bench/bench_core.py                 # the issue's cases, ~15-30 min on 2 cores
    python bench/bench_core.py --quick         # smaller cases, a few minutes
    python bench/bench_core.py --only d2d10k   # one case (names: see CASES)

Every measurement runs in a fresh subprocess (the same worker code for both engines), so
neither engine inherits the other's memory or threads; peak RSS is the subprocess's. The
compiled engine is warmed first (JIT cache filled), then timed. The baseline of a long case
may run fewer runs than the new engine (--baseline-runs); agent-rounds/s compare per run.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BASELINE = "e1b42df"

# name: (scheme, agents, runs, rounds, baseline runs, target ratio)
CASES = {
    "dt50": ({"kind": "dt"}, 50, 300, 300, 300, 3.0),
    "bs50": ({"kind": "bs", "k": 1}, 50, 300, 300, 300, 3.0),
    "d2d50": ({"kind": "d2d", "radius_m": 50.0}, 50, 300, 300, 300, None),
    "d2d10k": ({"kind": "d2d", "radius_m": 50.0}, 10_000, 10, 300, 2, 50.0),
    "d2d100k": ({"kind": "d2d", "radius_m": 50.0}, 100_000, 2, 100, 0, None),
    "d2d100k-mem": ({"kind": "d2d", "radius_m": 50.0}, 100_000, 10, 3, 0, None),
    "experiment": (None, 0, 300, 300, 300, None),
    "twin1000": (None, 1000, 1, 200, 1, 1.0),
}
QUICK = {"dt50": (300, 60), "bs50": (300, 60), "d2d50": (100, 60), "d2d10k": (10, 30),
         "d2d100k": (2, 10), "d2d100k-mem": (10, 2), "experiment": (30, 300),
         "twin1000": (1, 100)}


def worker(case: str, runs: int, rounds: int, warm: bool) -> dict:
    """Measure one case in this process (either engine, whichever `mavswarm` imports)."""
    import mavswarm
    from mavswarm.core.channel import ChannelConfig  # noqa: F401  (both engines have it)
    from mavswarm.core.schemes import SchemeConfig
    from mavswarm.mission import AgentsSpec, Mission
    from mavswarm.montecarlo import simulate

    scheme, agents, *_ = CASES[case]
    out: dict = {"engine": str(Path(mavswarm.__file__).parent)}
    if case == "experiment":
        from mavswarm.experiments import run_experiment

        with tempfile.TemporaryDirectory() as tmp:
            if warm:
                run_experiment("d2d-vs-bs", Path(tmp) / "warm", runs=2, progress=False)
            t = time.perf_counter()
            run_experiment("d2d-vs-bs", Path(tmp) / "out", runs=runs, progress=False)
            out["wall_s"] = time.perf_counter() - t
    elif case == "twin1000":
        out.update(_twin_core_call(agents, rounds))
    else:
        m = Mission(rounds=rounds, agents=AgentsSpec(agents), scheme=SchemeConfig(**scheme))
        if warm:  # fills the JIT cache for the kernels (and parallel variants) of this size
            simulate(Mission(rounds=min(rounds, 70) if agents <= 1000 else 2,
                             agents=AgentsSpec(agents),
                             scheme=SchemeConfig(**scheme)), runs=runs, seed=99)
        t, c = time.perf_counter(), time.process_time()
        simulate(m, runs=runs, seed=1)
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        out.update(wall_s=wall, cpu_s=cpu, rate=agents * runs * rounds / wall)
    out["peak_rss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return out


def _twin_core_call(agents: int, calls: int) -> dict:
    """Mean time of the live path's core call (swarm_round, runs = 1) on `agents` vehicles."""
    import numpy as np

    from mavswarm.core.pso import PsoParams, init_swarm
    from mavswarm.core.rng import BatchRng
    from mavswarm.core.schemes import SchemeConfig
    from mavswarm.core.step import swarm_round

    res = {}
    for kind, cfg in (("dt", SchemeConfig("dt")), ("bs", SchemeConfig("bs", k=2)),
                      ("d2d", SchemeConfig("d2d", radius_m=50.0))):
        rng = BatchRng(0, 1)
        pos = rng.random("init", (agents, 2)) * [640.0, 600.0]
        d = rng.random("sensor", (agents,)) * 300
        present = np.ones((1, agents), bool)
        state, spent = init_swarm(pos, d), np.zeros(1, np.int64)
        for _ in range(5):  # warm-up
            swarm_round(state, pos, d, present, cfg, PsoParams(), rng, spent, bounds_m=(640, 600))
        t = time.perf_counter()
        for _ in range(calls):
            out = swarm_round(state, pos, d, present, cfg, PsoParams(), rng, spent,
                              bounds_m=(640.0, 600.0))
            state = out.state
        res[f"{kind}_us"] = (time.perf_counter() - t) / calls * 1e6
    return res


def run_worker(case: str, runs: int, rounds: int, baseline_dir: Path | None) -> dict:
    """One measurement in a fresh subprocess; baseline_dir: import today's engine from there."""
    env = dict(os.environ)
    if baseline_dir is not None:
        env["PYTHONPATH"] = str(baseline_dir)
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", case, "--runs", str(runs),
           "--rounds", str(rounds)]
    if baseline_dir is not None:
        cmd.append("--baseline")
    r = subprocess.run(cmd, capture_output=True, text=True, env=env,
                       cwd=baseline_dir or ROOT, check=False)
    if r.returncode != 0:
        raise RuntimeError(f"worker {case} failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def extract_baseline(tmp: Path) -> Path:
    """Today's engine (commit BASELINE) as an importable `mavswarm` package under tmp."""
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", BASELINE, "mavswarm"],
                             capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(tmp)], input=archive, check=True)
    return tmp


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="smaller cases, a few minutes")
    ap.add_argument("--only", action="append", choices=sorted(CASES), help="run these cases")
    ap.add_argument("--no-baseline", action="store_true", help="skip today's engine")
    ap.add_argument("--json", type=Path, help="also write the figures here")
    ap.add_argument("--worker", choices=sorted(CASES), help=argparse.SUPPRESS)
    ap.add_argument("--baseline", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--runs", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--rounds", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        if not args.baseline:
            sys.path.insert(0, str(ROOT))
        print(json.dumps(worker(args.worker, args.runs, args.rounds, warm=not args.baseline)))
        return
    load = os.getloadavg()
    print(f"# bench_core {time.strftime('%Y-%m-%d %H:%M')}, {os.cpu_count()} CPUs, load "
          f"average {load[0]:.2f} at start; baseline = commit {BASELINE}", flush=True)
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        base = None if args.no_baseline else extract_baseline(Path(tmp))
        for case in args.only or list(CASES):
            scheme, agents, runs, rounds, base_runs, target = CASES[case]
            if args.quick:
                runs, rounds = QUICK[case]
                base_runs = min(base_runs, runs) if base_runs else 0
            new = run_worker(case, runs, rounds, None)
            old = run_worker(case, base_runs, rounds, base) if base and base_runs else None
            results[case] = {"new": new, "baseline": old, "runs": runs, "rounds": rounds,
                             "baseline_runs": base_runs, "target": target}
            print(_line(case, agents, runs, rounds, base_runs, new, old, target), flush=True)
    print(f"# load average at the end {os.getloadavg()[0]:.2f}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))


def _line(case, agents, runs, rounds, base_runs, new, old, target) -> str:
    goal = f"  (target >= {target:g}x)" if target else ""
    if case == "experiment":
        line = f"{case:12s} d2d-vs-bs, {runs} runs x {rounds} rounds: {new['wall_s']:.2f} s"
        if old:
            ratio = old["wall_s"] / new["wall_s"]
            line += f" | today's engine {old['wall_s']:.2f} s | {ratio:.1f}x"
        return line + "  (target < 5 s)"
    if case == "twin1000":
        parts = []
        for k in ("dt", "bs", "d2d"):
            us = new[f"{k}_us"]
            part = f"{k} {us:.0f} us"
            if old:
                part += f" vs {old[f'{k}_us']:.0f} us ({old[f'{k}_us'] / us:.1f}x)"
            parts.append(part)
        return f"{case:12s} live core call, {agents} vehicles, runs=1: " + ", ".join(parts) + goal
    line = (f"{case:12s} {agents}x{runs}x{rounds}: {new['rate']:.3e} agent-rounds/s "
            f"(cpu {new['cpu_s']:.1f} s, peak RSS {new['peak_rss_mib']:.0f} MiB)")
    if old:
        line += (f" | today's engine ({base_runs} runs) {old['rate']:.3e}, peak RSS "
                 f"{old['peak_rss_mib']:.0f} MiB | ratio {new['rate'] / old['rate']:.1f}x")
        # per CPU-second too: on a shared box the wall ratio swings with the CPU each one got
        cpu_ratio = (old["cpu_s"] / base_runs) / (new["cpu_s"] / runs)
        line += f" (per CPU-second {cpu_ratio:.1f}x)"
    return line + goal


if __name__ == "__main__":
    main()
