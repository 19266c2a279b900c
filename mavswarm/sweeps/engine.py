"""Run a sweep on dask.distributed: units stream back with `as_completed` and go to disk at once.

Without a client or scheduler address a `LocalCluster` is started (and closed afterwards) as
the cost model plans it (`units.plan_cluster`): one worker with a thread per core when every
cell runs the compiled loop (it releases the GIL; in-process, no sockets), else one
single-threaded worker process per core; a sweep shorter than a thread cluster's start-up
runs in this process. SIGINT / SIGTERM stop scheduling: in-flight units are cancelled (a
unit already running on a thread finishes first), every finished unit stays on disk, and
`SweepInterrupted` carries the exit code (130 / 143).
"""

from __future__ import annotations

import contextlib
import logging
import shutil
import signal
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from mavswarm.mission import MissionError
from mavswarm.sweeps.spec import Sweep, SweepError, load_sweep, parse_sweep
from mavswarm.sweeps.store import Folder
from mavswarm.sweeps.units import (
    ClusterPlan,
    Unit,
    compute_unit,
    plan_cluster,
    plan_units,
    runs_per_unit,
    write_unit,
)

_SIGNALS = {signal.SIGINT: 130, signal.SIGTERM: 143}


class SweepInterrupted(Exception):  # noqa: N818 (it is a stop, not an error)
    """SIGINT / SIGTERM arrived: finished units are kept; `code` is 130 or 143."""

    def __init__(self, code: int, done: int, total: int) -> None:
        super().__init__(f"interrupted: {done} of {total} runs on disk; run the same sweep "
                         "into the same folder to resume")
        self.code = code


@dataclass(frozen=True)
class SweepResult:
    """A finished sweep: its folder, the cells table rows and what this call computed."""

    out: Path
    sweep: Sweep
    cells: list[dict[str, Any]]
    computed_runs: int
    reused_runs: int
    units: int
    wall_s: float
    cluster: str = "none"  # where units ran: inline, threads, processes, external or none
    timing: dict[str, Any] = field(default_factory=dict)  # seconds per phase (sweep.json)


def sweep(
    spec: str | Path | Sweep | dict,
    out: str | Path | None = None,
    *,
    client: Any = None,
    scheduler: str | None = None,
    workers: int | None = None,
    runs: int | None = None,
    progress: bool = True,
    plots: bool = True,
    on_unit: Callable[[Unit], None] | None = None,
    cluster: str = "auto",
) -> SweepResult:
    """Run (or resume) a sweep into folder `out` and write its tables and plots.

    spec: a sweep file path, a parsed `Sweep`, or the mapping a sweep file holds.
    client: a `dask.distributed.Client` to run on (left open); else `scheduler` (an address,
    e.g. tcp://127.0.0.1:8786) is connected to, else a LocalCluster of `workers` threads or
    processes (default: one per core) is started, or the units run inline, as `cluster`
    says (auto: the cost model decides; inline, threads or processes force it). runs
    overrides the sweep's runs per cell.
    """
    sw = _as_sweep(spec, runs)
    check_memory(sw)
    if out is None:
        from mavswarm.report import default_out

        out = default_out("sweep")
    folder = Folder(Path(out), sw)
    t0 = time.perf_counter()
    fresh = not Path(out).exists()
    resuming = folder.open()
    try:
        units = folder.load_units()
        done = {c.index: set() for c in sw.cells}
        for u in units:
            done[u["cell"]].update(int(r) for r in u["run"])
        left = [(c.mission, sw.runs - sum(1 for r in done[c.index] if r < sw.runs))
                for c in sw.cells]
        if client is not None or scheduler is not None:  # units sized for processes
            plan = plan_cluster(left, workers, "processes")
            plan = ClusterPlan("external", plan.workers, plan.unit_seconds, plan.seconds)
        else:
            plan = plan_cluster(left, workers, cluster)
        todo = [u for c in sw.cells
                for u in plan_units(c.index, sw.unit_runs or
                                    runs_per_unit(c.mission, plan.unit_seconds), sw.runs,
                                    done[c.index])]
        total = len(sw.cells) * sw.runs
        need = sum(u.count for u in todo)
        if progress:
            verb = "resuming" if resuming else "sweep"
            where = "" if not todo else f" ({_where(plan)}, ~{plan.seconds:.0f} s CPU)"
            print(f"{verb} {sw.name}: {len(sw.cells)} cells x {sw.runs} runs; {need} runs in "
                  f"{len(todo)} units to compute{where}, {total - need} on disk -> "
                  f"{folder.out}", flush=True)
        t1 = time.perf_counter()
        if todo:
            stop: list[int] = []
            try:
                with _signals(stop):
                    if plan.mode == "inline":
                        units += _run_inline(sw, folder, todo, total - need, total, progress,
                                             on_unit, stop)
                    else:
                        with _client(client, scheduler, workers, plan) as cl:
                            units += _run(cl, sw, folder, todo, total - need, total,
                                          progress, on_unit, stop,
                                          None if plan.mode == "external" else 1,
                                          _preload if plots else None)
            except SweepInterrupted:
                folder.write_meta({"status": "interrupted"})
                raise
            except SweepError:  # e.g. no scheduler there: a new folder is not left behind
                if fresh and not any(folder.units_dir.glob("*.npz")):
                    folder.close()
                    shutil.rmtree(folder.out, ignore_errors=True)
                raise
        t2 = time.perf_counter()
        from mavswarm.sweeps.tables import collect, write_cells, write_curves, write_runs

        runs_ = collect(sw, units)
        write_runs(folder.out, sw, runs_)
        rows = write_cells(folder.out, sw, runs_)
        write_curves(folder.out, sw, runs_)
        t3 = time.perf_counter()
        wall = t3 - t0
        timing = {"wall_s": round(wall, 3), "computed_runs": need, "reused_runs": total - need,
                  "units_computed": len(todo), "cluster": plan.mode if todo else "none",
                  "setup_s": round(t1 - t0, 3), "compute_s": round(t2 - t1, 3),
                  "tables_s": round(t3 - t2, 3)}
        folder.write_meta({"status": "complete", "timing": timing})
        if plots:
            from mavswarm.sweeps.plots import plot_sweep

            plot_sweep(folder.out)
            timing["plots_s"] = round(time.perf_counter() - t3, 3)
            folder.write_meta({"status": "complete", "timing": timing})
    finally:
        folder.close()
    from mavswarm.sweeps.tables import cell_header

    header = cell_header(sw)
    cells = [dict(zip(header, r, strict=True)) for r in rows]
    return SweepResult(folder.out, sw, cells, need, total - need, len(todo), wall,
                       plan.mode if todo else "none", timing)


def _where(plan: ClusterPlan) -> str:
    if plan.mode in ("inline", "external"):
        return {"inline": "in this process", "external": "on the given cluster"}[plan.mode]
    return f"{plan.workers} worker {plan.mode}"


def check_memory(sw: Sweep) -> None:
    """SweepError unless each unit fits a worker and all per-run curves fit this process."""
    from mavswarm.memory import available_bytes, human

    need = 0
    for c in sw.cells:
        try:
            c.mission.check_memory(sw.unit_runs or runs_per_unit(c.mission))
        except MissionError as exc:
            raise SweepError(f"cell {c.index} [{c.label}]: {exc}") from None
        need += sw.runs * (c.mission.rounds + 1) * 3 * 8 * 2  # curves, and their tables
    have = available_bytes()
    if need > have:
        raise SweepError(f"runs: {len(sw.cells)} cells x {sw.runs} runs need about "
                         f"{human(need)} for the tables; this machine has {human(have)} "
                         "available")


def _as_sweep(spec: str | Path | Sweep | dict, runs: int | None) -> Sweep:
    if isinstance(spec, Sweep):
        if runs is None:
            return spec
        from dataclasses import replace

        return replace(spec, runs=runs)
    if isinstance(spec, dict):
        return parse_sweep(spec, runs=runs)
    return load_sweep(spec, runs=runs)


@contextlib.contextmanager
def _client(client: Any, scheduler: str | None, workers: int | None,
            plan: ClusterPlan) -> Iterator[Any]:
    from distributed import Client, LocalCluster

    if client is not None:
        yield client
        return
    if scheduler is not None:
        try:
            cl = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError, ValueError, TypeError) as exc:
            raise SweepError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
        try:
            if workers:
                cl.wait_for_workers(workers, timeout=60)
            yield cl
        finally:
            cl.close()
        return
    common: dict[str, Any] = {
        "dashboard_address": ":0", "scheduler_kwargs": {"dashboard": False},
        # CRITICAL: a worker's heartbeat racing the scheduler's shutdown logs an ERROR
        # traceback; task errors still reach the client through futures
        "silence_logs": logging.CRITICAL}
    if plan.mode == "threads":  # in-process (inproc transport): no sockets, no imports
        kw = {"n_workers": 1, "threads_per_worker": plan.workers, "processes": False}
    else:
        kw = {"n_workers": plan.workers, "threads_per_worker": 1, "processes": True,
              "host": "127.0.0.1", "preload": ["mavswarm.sweeps.worker_setup"]}
    import dask

    # no dashboard here, so no use for the workers' stack sampler (every 10 ms, ~1 s of CPU
    # in a 10 s sweep); the config reaches worker processes through their nanny
    with dask.config.set({"distributed.worker.profile.enabled": False}), \
            LocalCluster(**kw, **common) as cluster, Client(cluster) as cl:
        yield cl


def _keep(folder: Folder, u: Unit, data: dict, results: list[dict], bar: Any,
          on_unit: Callable[[Unit], None] | None) -> None:
    """A computed unit: written to the folder, kept for the tables, shown as progress."""
    write_unit(folder.units_dir, u, folder.fingerprint, data)
    data["cell"] = u.cell
    results.append(data)
    bar.update(u.count)
    if on_unit is not None:
        on_unit(u)


def _run_inline(sw: Sweep, folder: Folder, todo: list[Unit], done: int, total: int,
                progress: bool, on_unit: Callable[[Unit], None] | None,
                stop: list[int]) -> list[dict]:
    """Compute the units one after another in this process (a sweep shorter than a
    cluster's start-up), writing each as it completes; a signal stops between units."""
    missions = {c.index: c.mission for c in sw.cells}
    results: list[dict] = []
    with tqdm(total=total, initial=done, unit="run", disable=not progress, desc=sw.name,
              smoothing=0.05) as bar:
        for u in todo:
            if stop:
                raise SweepInterrupted(stop[0], done, total)
            m = missions[u.cell]
            _keep(folder, u, compute_unit(m, m.seed, u.start, u.count), results, bar, on_unit)
            done += u.count
    if stop:
        raise SweepInterrupted(stop[0], done, total)
    return results


def _preload() -> None:
    """Import what the tables and plots need while the first units run (the workers then
    load their kernels from the JIT cache one at a time: a core is free)."""
    from mavswarm.plots.style import pyplot
    from mavswarm.sweeps import plots, tables  # noqa: F401

    pyplot()


def _run(cl: Any, sw: Sweep, folder: Folder, todo: list[Unit], done: int, total: int,
         progress: bool, on_unit: Callable[[Unit], None] | None, stop: list[int],
         kernel_threads: int | None, started: Callable[[], None] | None = None) -> list[dict]:
    """Submit units (a bounded window in flight), write each as it completes; `started` is
    called once the first window is submitted."""
    from distributed import as_completed

    token = uuid.uuid4().hex[:8]
    missions = {c.index: c.mission for c in sw.cells}
    queue = iter(todo)
    pending: dict[Any, Unit] = {}
    ac = as_completed()

    def submit() -> bool:
        u = next(queue, None)
        if u is None:
            return False
        m = missions[u.cell]
        f = cl.submit(compute_unit, m, m.seed, u.start, u.count, kernel_threads, pure=False,
                      key=f"mavswarm-unit-{u.name}-{token}")
        pending[f] = u
        ac.add(f)
        return True

    def window() -> int:  # enough queued that no worker idles while this loop writes
        return max(8, 3 * sum(cl.nthreads().values()))

    def finish(f: Any) -> None:
        nonlocal done
        u = pending.pop(f)
        data = f.result()
        f.release()
        _keep(folder, u, data, results, bar, on_unit)
        done += u.count

    results: list[dict] = []
    if stop:
        raise SweepInterrupted(stop[0], done, total)
    with tqdm(total=total, initial=done, unit="run", disable=not progress, desc=sw.name,
              smoothing=0.05) as bar:
        w = window()
        while len(pending) < w and submit():
            pass
        if started is not None:
            started()
        while pending and not stop:
            try:
                with _wakeable(stop):
                    batch = ac.next_batch(block=True)
            except _Wake:
                break
            for f in batch:
                finish(f)
            w = window() if len(results) % 16 == 0 else w  # workers may join or leave
            while not stop and len(pending) < w and submit():
                pass
        if stop:
            for f in ac.next_batch(block=False):  # finished while the signal arrived: keep
                if f in pending and f.status == "finished":
                    finish(f)
            cl.cancel(list(pending))
            raise SweepInterrupted(stop[0], done, total)
    return results


class _Wake(Exception):  # noqa: N818
    """Raised by the signal handler to leave a blocking wait for results."""


_waiting: list[bool] = [False]


@contextlib.contextmanager
def _wakeable(stop: list[int]) -> Iterator[None]:
    """Within this block a SIGINT/SIGTERM raises _Wake (outside it only sets `stop`)."""
    if stop:
        raise _Wake
    _waiting[0] = True
    try:
        yield
    finally:
        _waiting[0] = False


@contextlib.contextmanager
def _signals(stop: list[int]) -> Iterator[None]:
    """SIGINT/SIGTERM append their exit code to `stop` instead of killing the process."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, _frame: object) -> None:
        stop.append(_SIGNALS[signum])
        if _waiting[0]:
            _waiting[0] = False
            raise _Wake

    old = {s: signal.signal(s, handler) for s in _SIGNALS}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
