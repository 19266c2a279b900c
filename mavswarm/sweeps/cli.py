"""`mavswarm sweep` and the Dask flags it shares with `mavswarm experiment`."""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Callable
from pathlib import Path

MODES = ("auto", "inline", "threads", "processes")  # = mavswarm.sweeps.units.MODES
_ADDRESS = re.compile(r"^(tcp|tls|inproc|ucx)://[^\s/]+(:\d{1,5})?/?$")


def scheduler_address(text: str) -> str:
    """Check a Dask scheduler address such as tcp://127.0.0.1:8786."""
    if not _ADDRESS.match(text):
        raise argparse.ArgumentTypeError(
            f"--scheduler must look like tcp://HOST:PORT, got {text!r}")
    return text


def add_dask_arguments(p: argparse.ArgumentParser, count: Callable[[str], int]) -> None:
    """--scheduler and --workers."""
    p.add_argument("--scheduler", type=scheduler_address, metavar="ADDRESS",
                   help="run on an existing Dask cluster (tcp://HOST:PORT); default: a "
                        "LocalCluster with one worker process per core")
    p.add_argument("--workers", type=count, metavar="N",
                   help="LocalCluster worker threads or processes (default: one per core); "
                        "with --scheduler, wait until N workers are connected")
    p.add_argument("--cluster", choices=MODES, default="auto",
                   help="without --scheduler: auto (default: the cost model picks), inline "
                        "(this process), threads (one in-process worker, a thread per core) "
                        "or processes (a worker process per core)")


def add_sweep_parser(sub: argparse._SubParsersAction, count: Callable[[str], int]) -> None:
    """The `sweep` subcommand."""
    p = sub.add_parser("sweep", help="a grid of missions x Monte-Carlo runs on Dask "
                                     "(resumable; CIs, curves, plots)")
    p.add_argument("sweep", type=Path, metavar="SWEEP.yaml")
    p.add_argument("--out", type=Path, help="output folder; run again into it to resume "
                   "(default: a new folder runs/sweep-<time>-<pid>)")
    add_dask_arguments(p, count)
    p.add_argument("--runs", type=count,
                   help="Monte-Carlo runs per cell (default: the sweep file's `runs`)")
    p.add_argument("--no-plots", action="store_true", help="tables only (redraw later from "
                   "the CSV files)")


def run_sweep_command(args: argparse.Namespace) -> int:
    """Run `mavswarm sweep`; exit code 0, 2 (bad input), 130 / 143 (interrupted)."""
    from mavswarm.sweeps.engine import SweepInterrupted, sweep
    from mavswarm.sweeps.spec import load_sweep

    sw = load_sweep(args.sweep, runs=args.runs)  # validates every cell before anything runs
    return report_run(lambda: sweep(sw, args.out, scheduler=args.scheduler, workers=args.workers,
                              progress=not args.quiet, plots=not args.no_plots,
                              cluster=args.cluster), SweepInterrupted)


def report_run(call: Callable[[], object], interrupted: type[Exception]) -> int:
    try:
        res = call()
    except interrupted as exc:
        print(f"mavswarm: {exc}", file=sys.stderr)
        return exc.code  # type: ignore[attr-defined]
    print(f"wrote {res.out}: {len(res.cells)} cells, {res.computed_runs} runs computed, "  # type: ignore[attr-defined]
          f"{res.reused_runs} reused, {_target(res.sweep)}")  # type: ignore[attr-defined]
    return 0


def _target(sw) -> str:
    """The target the cells ask for: 'target 90% within 10 m' (or each distinct one)."""
    targets = sorted({(c.mission.metrics.fraction, c.mission.metrics.arrival_radius_m)
                      for c in sw.cells})
    return "target " + " / ".join(f"{f:.0%} within {r:g} m" for f, r in targets)
