"""Work units: (cell, a contiguous chunk of run indices), computed on a Dask worker.

A unit's results depend only on (mission, seed, run indices), so any chunking gives the same
per-run rows. Chunks are sized by a cost model to take a few seconds on one core, so a
10,000-agent cell and a 20-agent cell both load-balance.
"""

from __future__ import annotations

import bisect
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mavswarm.mission import Mission
from mavswarm.montecarlo import simulate

UNIT_SECONDS = 4.0
MAX_UNIT_RUNS = 1000
# Cost model, seconds on one core of the development machine (numpy engine): a fixed cost
# per round of a batch (higher for d2d's radius search), plus a cost per (run, agent, round),
# larger where the scheme's exchange scales with the swarm (d2d, bs with k = all others).
_ROUND_S = 1.5e-3
_D2D_ROUND_S = 3.0e-3
_AGENT_ROUND_S = 1.0e-6
_PAIR_ROUND_S = 0.08e-6
_MAX_FIXED_SHARE = 0.1  # a unit is at least this vectorised: fixed cost <= 10% of it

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
    """Estimated seconds one run of `m` adds to a batch (cost model above)."""
    n = m.agents.count
    per_agent = _AGENT_ROUND_S
    if m.scheme.kind == "d2d" or (m.scheme.kind == "bs" and m.scheme.k is None):
        per_agent += _PAIR_ROUND_S * n
    return m.rounds * n * per_agent


def runs_per_unit(m: Mission, unit_seconds: float = UNIT_SECONDS) -> int:
    """Runs per unit: about `unit_seconds` of work, and enough runs that the per-round fixed
    cost of a batch stays under 10% of the unit (so chunking costs little vectorisation)."""
    fixed = m.rounds * (_D2D_ROUND_S if m.scheme.kind == "d2d" else _ROUND_S)
    per_run = run_seconds(m)
    by_time = (unit_seconds - fixed) / per_run
    by_share = fixed * (1 - _MAX_FIXED_SHARE) / _MAX_FIXED_SHARE / per_run
    return int(max(1, min(MAX_UNIT_RUNS, max(by_time, by_share))))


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


def compute_unit(mission: Mission, seed: int, start: int, count: int) -> dict[str, np.ndarray]:
    """Simulate runs start..start+count-1; per-run figures (R,) and curves (T+1, R)."""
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
