"""Work units: (cell, a contiguous chunk of run indices), computed on a Dask worker.

A unit's results depend only on (mission, seed, run indices), so any chunking gives the same
per-run rows. Chunks are sized by a cost model, and the same model picks where the units run
(`plan_cluster`): in this process when the whole sweep is shorter than starting a cluster,
on worker threads when every cell runs the compiled loop (it releases the GIL), else on
worker processes.
"""

from __future__ import annotations

import bisect
import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mavswarm.mission import Mission
from mavswarm.montecarlo import compiled_rounds, simulate

UNIT_SECONDS = 4.0  # a unit on a worker process: its pickling and scheduling stay < 1%
THREAD_UNIT_SECONDS = 0.5  # on worker threads a unit costs ~1 ms: small units balance better
MIN_UNIT_SECONDS = 0.05
UNITS_PER_WORKER = 6  # at least this many units per worker (the tail waits for one unit)
MAX_UNIT_RUNS = 1000
# Cost model: CPU seconds on one core of the development machine (2 GHz Xeon, 2026-12, the
# compiled engine; `python bench/bench_experiment.py` prints it against the measured time per
# cell). Compiled loop (`montecarlo.compiled_rounds`): per agent-round, plus per BS inquiry,
# plus D2D's neighbour search (pairs below BRUTE_MAX_AGENTS agents, then a k-d tree).
_FUSED_AGENT_ROUND_S = 0.10e-6
_LOSSY_AGENT_ROUND_S = 0.02e-6
_BS_INQUIRY_S = 0.025e-6
_D2D_PAIR_S = 4.0e-9  # per other agent, small swarms
_D2D_LOSSY_S = 0.15e-6  # small lossy swarms sort the readings
_D2D_TREE_S = 0.05e-6  # x sqrt(agents), large swarms (denser neighbourhoods as they cluster)
_FUSED_UNIT_S = 5e-3  # per unit: initial positions, keys, result arrays
# Per-round path (a per-round budget, plug-in schemes): Python per round, then per agent-round.
_ROUND_S = 1.5e-3
_AGENT_ROUND_S = 0.6e-6
_PAIR_ROUND_S = 0.08e-6  # d2d / bs with k = all others, per other agent
_MAX_FIXED_SHARE = 0.1  # a unit is at least this vectorised: fixed cost <= 10% of it
_BRUTE_MAX_AGENTS = 128  # mavswarm.core.d2d.BRUTE_MAX_AGENTS (not imported: a worker import)
# Starting a LocalCluster and its first task, seconds: threads (in-process) / processes.
THREAD_CLUSTER_S = 0.25
PROCESS_CLUSTER_S = 4.0

SCALARS = ("rounds_to_target", "tx_to_target", "final_mean_distance_m",
           "final_fraction_within", "total_tx", "budget_stopped")
CURVES = ("mean_m", "within", "cum_tx")


@dataclass(frozen=True)
class Unit:
    """Runs start..start+count-1 of cell `cell`."""

    cell: int
    start: int
    count: int

    @property
    def name(self) -> str:
        """File stem of this unit's results."""
        return f"c{self.cell:05d}-r{self.start:07d}-{self.start + self.count - 1:07d}"


def run_seconds(m: Mission) -> float:
    """Estimated CPU seconds one run of `m` adds to a unit (cost model above)."""
    n, sch = m.agents.count, m.scheme
    lossy = not sch.channel.lossless
    if compiled_rounds(m):
        per = _FUSED_AGENT_ROUND_S + (_LOSSY_AGENT_ROUND_S if lossy else 0.0)
        if sch.kind == "bs":
            k = n - 1 if sch.k is None else min(sch.k, n - 1)
            per += 0.0 if k >= n - 1 and not lossy else _BS_INQUIRY_S * k  # all: no picks
        elif sch.kind == "d2d":
            per += _D2D_PAIR_S * n + (_D2D_LOSSY_S if lossy else 0.0) \
                if n <= _BRUTE_MAX_AGENTS else _D2D_TREE_S * math.sqrt(n)
        return m.rounds * n * per
    per = _AGENT_ROUND_S
    if sch.kind == "d2d" or (sch.kind == "bs" and sch.k is None):
        per += _PAIR_ROUND_S * n
    return m.rounds * n * per


def fixed_seconds(m: Mission) -> float:
    """Estimated CPU seconds a unit of `m` costs whatever its runs (per-round Python)."""
    return _FUSED_UNIT_S if compiled_rounds(m) else _FUSED_UNIT_S + m.rounds * _ROUND_S


def runs_per_unit(m: Mission, unit_seconds: float = UNIT_SECONDS) -> int:
    """Runs per unit: about `unit_seconds` of work, and enough runs that the fixed cost of a
    unit stays under 10% of it (so chunking costs little vectorisation)."""
    fixed = fixed_seconds(m)
    per_run = run_seconds(m)
    by_time = (unit_seconds - fixed) / per_run
    by_share = fixed * (1 - _MAX_FIXED_SHARE) / _MAX_FIXED_SHARE / per_run
    return int(max(1, min(MAX_UNIT_RUNS, max(by_time, by_share))))


@dataclass(frozen=True)
class ClusterPlan:
    """Where a sweep's units run: `mode` inline | threads | processes, on `workers` workers
    (threads or processes), each unit of about `unit_seconds` (estimated `seconds` in all)."""

    mode: str
    workers: int
    unit_seconds: float
    seconds: float


MODES = ("auto", "inline", "threads", "processes")


def plan_cluster(missions: list[tuple[Mission, int]], workers: int | None = None,
                 mode: str = "auto") -> ClusterPlan:
    """Choose where to run (mission, runs to compute) pairs: inline when the estimate is below
    a thread cluster's start-up, threads when every mission runs the compiled loop (GIL
    released), else processes; `mode` other than auto forces it. Units are sized so each
    worker gets several (a short sweep) up to UNIT_SECONDS (processes) or
    THREAD_UNIT_SECONDS (threads)."""
    if mode not in MODES:
        raise ValueError(f"cluster mode must be one of {MODES}, got {mode!r}")
    n = max(1, workers or len(os.sched_getaffinity(0)))
    total = sum(runs * run_seconds(m) + fixed_seconds(m) for m, runs in missions if runs)
    if mode == "auto":
        if total < THREAD_CLUSTER_S:
            mode = "inline"
        elif all(compiled_rounds(m) for m, runs in missions if runs):
            mode = "threads"
        else:
            mode = "processes"
    if mode == "inline":
        return ClusterPlan(mode, 1, UNIT_SECONDS, total)
    cap = THREAD_UNIT_SECONDS if mode == "threads" else UNIT_SECONDS
    unit = max(MIN_UNIT_SECONDS, min(cap, total / (n * UNITS_PER_WORKER)))
    return ClusterPlan(mode, n, unit, total)


def plan_units(cell: int, chunk: int, runs: int, done: set[int]) -> list[Unit]:
    """Units covering the runs 0..runs-1 of `cell` not in `done`, on the fixed chunk grid."""
    finished = sorted(r for r in done if 0 <= r < runs)
    out = []
    for lo in range(0, runs, chunk):
        hi = min(lo + chunk, runs)
        i = bisect.bisect_left(finished, lo)
        start = lo
        while i < len(finished) and finished[i] < hi:  # split around finished runs
            if finished[i] > start:
                out.append(Unit(cell, start, finished[i] - start))
            start = finished[i] + 1
            i += 1
        if start < hi:
            out.append(Unit(cell, start, hi - start))
    return out


def compute_unit(mission: Mission, seed: int, start: int, count: int,
                 kernel_threads: int | None = None) -> dict[str, np.ndarray]:
    """Simulate runs start..start+count-1; per-run figures (R,) and curves (T+1, R).

    kernel_threads: numba threads of this (worker) thread's kernels (thread-local; 1 where
    the cluster already has a worker per core), None to leave numba's setting."""
    if kernel_threads is not None:
        import numba

        numba.set_num_threads(min(kernel_threads, numba.config.NUMBA_NUM_THREADS))
    res = simulate(mission, runs=count, seed=seed, run_offset=start)
    cum = res.cum_tx
    stopped = res.budget_stopped
    return {
        "run": np.asarray(res.run_ids, dtype=np.int64),
        "rounds_to_target": np.asarray(res.rounds_to_target, dtype=np.int64),
        "tx_to_target": np.asarray(res.tx_to_target, dtype=np.int64),
        "final_mean_distance_m": res.mean_m[-1].astype(np.float64),
        "final_fraction_within": res.within[-1].astype(np.float64),
        "total_tx": cum[-1].astype(np.int64),
        "budget_stopped": (np.zeros(count, bool) if stopped is None else stopped.astype(bool)),
        "mean_m": res.mean_m.astype(np.float64),
        "within": res.within.astype(np.float64),
        "cum_tx": cum.astype(np.int64),
    }


def write_unit(folder: Path, unit: Unit, fingerprint: str, data: dict[str, np.ndarray]) -> Path:
    """Write one unit's results atomically (temp file, then rename) as units/NAME.npz."""
    folder.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{unit.name}.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, cell=np.int64(unit.cell), fingerprint=np.str_(fingerprint), **data)
        path = folder / f"{unit.name}.npz"
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


class UnitFileError(ValueError):
    """A unit file that does not belong to this sweep or is damaged."""


def read_unit(path: Path, fingerprint: str, rounds: dict[int, int]) -> dict[str, np.ndarray]:
    """Load and check one unit file against the sweep's fingerprint and cells' rounds."""
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError) as exc:
        raise UnitFileError(f"{path}: unreadable unit file ({exc})") from None
    if str(data.get("fingerprint")) != fingerprint:
        raise UnitFileError(f"{path}: belongs to another sweep")
    cell = int(data["cell"])
    if cell not in rounds:
        raise UnitFileError(f"{path}: cell {cell} is not in this sweep")
    n = data["run"].shape[0]
    ok = all(data.get(k) is not None and data[k].shape == (n,) for k in SCALARS)
    ok &= all(data.get(k) is not None and data[k].shape == (rounds[cell] + 1, n) for k in CURVES)
    if not ok or n == 0:
        raise UnitFileError(f"{path}: damaged unit file (missing or misshapen arrays)")
    data["cell"] = cell
    return data
