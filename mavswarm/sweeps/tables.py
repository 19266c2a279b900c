"""The sweep's tables from its unit files: runs.csv, cells.csv, curves.csv (and runs.parquet).

Rows are ordered by (cell, run), floats written at full precision, so the tables depend only
on the per-run results, never on how the runs were chunked, scheduled or resumed.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from mavswarm.report import write_csv
from mavswarm.sweeps.spec import Sweep
from mavswarm.sweeps.stats import mean_ci, median_ci, wilson_ci
from mavswarm.sweeps.units import CURVES, SCALARS

Runs = dict[int, dict[str, np.ndarray]]  # cell -> per-run arrays, sorted by run index


def collect(sweep: Sweep, units: list[dict[str, np.ndarray]]) -> Runs:
    """Merge unit results per cell, keep runs 0..sweep.runs-1, each once, sorted by run."""
    out: Runs = {}
    for cell in sweep.cells:
        parts = [u for u in units if u["cell"] == cell.index]
        if not parts:
            continue
        run = np.concatenate([u["run"] for u in parts])
        order = np.argsort(run, kind="stable")
        run = run[order]
        keep = np.concatenate([[True], run[1:] != run[:-1]]) & (run < sweep.runs)
        idx = order[keep]
        merged = {"run": run[keep]}
        for k in SCALARS:
            merged[k] = np.concatenate([u[k] for u in parts])[idx]
        for k in CURVES:
            merged[k] = np.concatenate([u[k] for u in parts], axis=1)[:, idx]
        out[cell.index] = merged
    return out


def _cell_columns(sweep: Sweep) -> tuple[list[str], dict[int, list[Any]]]:
    values = {c.index: [_csv_value(v) for v in sweep.values(c).values()] for c in sweep.cells}
    return ["cell", *sweep.keys], {i: [i, *v] for i, v in values.items()}


def _csv_value(v: Any) -> Any:
    return "null" if v is None else v


def run_header(sweep: Sweep) -> list[str]:
    """Columns of runs.csv."""
    t = sweep.target_label
    return [*_cell_columns(sweep)[0], "seed", "run", f"rounds_to_{t}", f"tx_to_{t}",
            "final_mean_distance_m", "final_fraction_within", "total_tx", "budget_stopped"]


def write_runs(out: Path, sweep: Sweep, runs: Runs) -> int:
    """runs.csv: one row per (cell, run); -1 in rounds/tx to target means never."""
    _, cols = _cell_columns(sweep)
    rows = []
    for cell in sweep.cells:
        r = runs.get(cell.index)
        if r is None:
            continue
        for i in range(r["run"].shape[0]):
            rows.append([*cols[cell.index], cell.mission.seed, int(r["run"][i]),
                         int(r["rounds_to_target"][i]), int(r["tx_to_target"][i]),
                         float(r["final_mean_distance_m"][i]),
                         float(r["final_fraction_within"][i]), int(r["total_tx"][i]),
                         int(bool(r["budget_stopped"][i]))])
    header = run_header(sweep)
    write_csv(out / "runs.csv", header, rows)
    _maybe_parquet(out / "runs.parquet", header, rows)
    return len(rows)


def _maybe_parquet(path: Path, header: list[str], rows: list[list[Any]]) -> bool:
    """runs.parquet too when pyarrow is installed (an optional extra, not a dependency)."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return False
    cols = {h: [str(row[j]) if isinstance(row[j], str) else row[j] for row in rows]
            for j, h in enumerate(header)}
    table = pa.table({h: _pa_column(pa, v) for h, v in cols.items()})
    pq.write_table(table, path)
    return True


def _pa_column(pa: Any, values: list[Any]) -> Any:
    try:
        return pa.array(values)
    except (pa.ArrowInvalid, pa.ArrowTypeError):
        return pa.array([str(v) for v in values])


FIGURES = ("final_mean_distance_m", "final_fraction_within", "total_tx")


def cell_header(sweep: Sweep) -> list[str]:
    """Columns of cells.csv."""
    t = sweep.target_label
    cols = [*_cell_columns(sweep)[0], "label", "n"]
    for fig in (f"rounds_to_{t}", f"tx_to_{t}"):
        cols += [f"{fig}_median", f"{fig}_median_lo", f"{fig}_median_hi",
                 f"{fig}_mean_reached", f"{fig}_mean_reached_lo", f"{fig}_mean_reached_hi"]
    for fig in FIGURES:
        cols += [f"{fig}_mean", f"{fig}_mean_lo", f"{fig}_mean_hi",
                 f"{fig}_median", f"{fig}_median_lo", f"{fig}_median_hi"]
    for prop in (f"reached_{t}", "budget_stopped"):
        cols += [f"{prop}_fraction", f"{prop}_lo", f"{prop}_hi"]
    return cols


def cell_rows(sweep: Sweep, runs: Runs) -> list[list[Any]]:
    """One row per cell with n, means, medians and 95% intervals of each per-run figure."""
    _, cols = _cell_columns(sweep)
    rows = []
    for cell in sweep.cells:
        r = runs.get(cell.index)
        if r is None:
            continue
        row: list[Any] = [*cols[cell.index], cell.label, int(r["run"].shape[0])]
        for k in ("rounds_to_target", "tx_to_target"):
            x = r[k].astype(float)
            reached = x[x >= 0]
            row += _num(median_ci(np.where(x >= 0, x, np.inf))) + _num(mean_ci(reached))
        for k in FIGURES:
            row += _num(mean_ci(r[k])) + _num(median_ci(r[k]))
        n = int(r["run"].shape[0])
        row += _num(wilson_ci(int((r["rounds_to_target"] >= 0).sum()), n))
        row += _num(wilson_ci(int(r["budget_stopped"].sum()), n))
        rows.append(row)
    return rows


def _num(values: tuple[float, ...]) -> list[Any]:
    """Blank for NaN (undefined), 'inf' for never; floats at full precision."""
    return ["" if math.isnan(v) else ("inf" if math.isinf(v) else float(v)) for v in values]


def write_cells(out: Path, sweep: Sweep, runs: Runs) -> list[list[Any]]:
    """cells.csv."""
    rows = cell_rows(sweep, runs)
    write_csv(out / "cells.csv", cell_header(sweep), rows)
    return rows


CURVE_HEADER = ["cell", "round", "mean_distance_m", "mean_distance_m_p5", "mean_distance_m_p95",
                "fraction_within", "fraction_within_p5", "fraction_within_p95", "mean_cum_tx"]


def write_curves(out: Path, sweep: Sweep, runs: Runs) -> None:
    """curves.csv: per cell and round, mean over runs and the 5-95% band across runs."""
    rows = []
    for cell in sweep.cells:
        r = runs.get(cell.index)
        if r is None:
            continue
        d, w = r["mean_m"], r["within"]
        dq = np.percentile(d, [5, 95], axis=1)
        wq = np.percentile(w, [5, 95], axis=1)
        dm, wm, tm = d.mean(axis=1), w.mean(axis=1), r["cum_tx"].mean(axis=1)
        for t in range(d.shape[0]):
            rows.append([cell.index, t, float(dm[t]), float(dq[0, t]), float(dq[1, t]),
                         float(wm[t]), float(wq[0, t]), float(wq[1, t]), float(tm[t])])
    write_csv(out / "curves.csv", CURVE_HEADER, rows)
