"""Sweep plots, redrawn from a sweep folder's files (sweep.json, cells.csv, curves.csv), so
`mavswarm plot DIR` can call `plot_sweep(DIR)`. PNG and PDF at one IEEE column (3.5 in).

Generic layout: per swept key, `by_<key>`: median rounds to the target (exact 95% interval
band) and the mean final distance (t interval band) vs that key, one line per setting of the
other keys; `curves`: mean distance per round with its 5-95% band across runs. A sweep file's
`plots:` names another layout (the paper's experiments, in mavswarm.experiments).
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mavswarm.plots.style import plain_log
from mavswarm.report import pyplot

COLUMN_IN = 3.5
# legends right of the axes, off the data (tight_layout makes room for them)
OUTSIDE = {"loc": "center left", "bbox_to_anchor": (1.01, 0.5), "borderaxespad": 0.0}
MAX_LINES = 10
STYLE = {"font.size": 7, "axes.titlesize": 7, "axes.labelsize": 7, "legend.fontsize": 6,
         "xtick.labelsize": 6, "ytick.labelsize": 6, "lines.linewidth": 1.0,
         "lines.markersize": 3, "axes.grid": True, "grid.alpha": 0.3, "legend.frameon": False,
         "pdf.fonttype": 42, "ps.fonttype": 42}  # TrueType in the PDF, as mavswarm.plots


@dataclass(frozen=True)
class SweepData:
    """A sweep folder as read back: meta (sweep.json), cells.csv rows, curves by cell."""

    out: Path
    meta: dict[str, Any]
    cells: list[dict[str, str]]
    curves: dict[int, dict[str, np.ndarray]]

    @property
    def keys(self) -> list[str]:
        """The swept keys (dotted mission paths)."""
        return list(self.meta.get("swept_keys", []))

    @property
    def target(self) -> str:
        """Suffix of the target columns, e.g. '90pct'."""
        return str(self.meta.get("target", "90pct"))

    def cell_values(self, cell: int) -> dict[str, Any]:
        """Swept key -> value of `cell` (from sweep.json)."""
        return dict(self.meta["cells"][cell]["values"])

    def column(self, cell_row: dict[str, str], name: str) -> float:
        """A numeric cells.csv entry ('' -> NaN, 'inf' -> inf)."""
        text = cell_row.get(name, "")
        return math.nan if text == "" else float(text)


def load(out: Path) -> SweepData:
    """Read a sweep folder's sweep.json, cells.csv and curves.csv."""
    out = Path(out)
    meta = json.loads((out / "sweep.json").read_text())
    with (out / "cells.csv").open(newline="") as f:
        cells = list(csv.DictReader(f))
    cols: dict[int, dict[str, list[float]]] = {}
    with (out / "curves.csv").open(newline="") as f:
        for row in csv.DictReader(f):
            c = cols.setdefault(int(row["cell"]), {})
            for k, v in row.items():
                if k != "cell":
                    c.setdefault(k, []).append(float(v))
    curves = {cell: {k: np.asarray(v) for k, v in c.items()} for cell, c in cols.items()}
    return SweepData(out, meta, cells, curves)


@contextlib.contextmanager
def style() -> Iterator[Any]:
    """pyplot with the column-width style applied."""
    plt = pyplot()
    with plt.rc_context(STYLE):
        yield plt


def save(fig: Any, out: Path, stem: str) -> list[Path]:
    """Write `stem`.png and `stem`.pdf at the figure's exact size (one IEEE column); close it."""
    from mavswarm.plots.style import save as save_figure

    return save_figure(fig, out, stem)


def plot_sweep(out: Path) -> list[Path]:
    """Draw every plot of the sweep in folder `out` from its files; return the files."""
    data = load(out)
    layout = data.meta.get("sweep", {}).get("plots", "sweep")
    if layout != "sweep":
        from mavswarm.experiments import PLOTS

        return PLOTS[layout](data)
    files = []
    for key in data.keys:
        if len({_fmt(data.cell_values(int(r["cell"]))[key]) for r in data.cells}) > 1:
            files += plot_by_key(data, key)
    files += plot_curves(data)
    return files


def _fmt(v: Any) -> str:
    return "null" if v is None else f"{v:g}" if isinstance(v, float) else str(v)


def _categories(values: list[Any]) -> list[str] | None:
    """None for numeric values (plotted at their value); else the category labels in order."""
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        return None
    return list(dict.fromkeys(_fmt(v) for v in values))


def _x(v: Any, cats: list[str] | None) -> float:
    return float(v) if cats is None else float(cats.index(_fmt(v)))


def _nan_inf(a: list[float]) -> np.ndarray:
    x = np.asarray(a, dtype=float)
    return np.where(np.isfinite(x), x, np.nan)


def _yerr(y: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    return np.vstack([np.clip(y - lo, 0, None), np.clip(hi - y, 0, None)])


def plot_by_key(data: SweepData, key: str) -> list[Path]:
    """Headline figures vs `key`, one line per setting of the other swept keys."""
    others = [k for k in data.keys if k != key]
    groups: dict[str, list[dict[str, str]]] = {}
    for row in data.cells:
        v = data.cell_values(int(row["cell"]))
        label = ", ".join(f"{k.split('.')[-1]}={_fmt(v[k])}" for k in others) or "all"
        groups.setdefault(label, []).append(row)
    t = data.target
    rounds = f"rounds_to_{t}_median"
    dist = "final_mean_distance_m_mean"
    cats = _categories([data.cell_values(int(r["cell"]))[key] for r in data.cells])
    with style() as plt:
        fig, axes = plt.subplots(2, 1, figsize=(COLUMN_IN, 4.0), sharex=True)
        for i, (label, rows) in enumerate(groups.items()):
            xs = [_x(data.cell_values(int(r["cell"]))[key], cats) for r in rows]
            order = np.argsort(xs, kind="stable")
            x = np.asarray(xs)[order]
            for ax, col in ((axes[0], rounds), (axes[1], dist)):
                y = _nan_inf([data.column(rows[j], col) for j in order])
                lo = _nan_inf([data.column(rows[j], f"{col}_lo") for j in order])
                hi = _nan_inf([data.column(rows[j], f"{col}_hi") for j in order])
                line = ax.plot(x, y, "o-", label=label if i < MAX_LINES else None)[0]
                ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.15, lw=0)
                ax.errorbar(x, y, yerr=_yerr(y, lo, hi), fmt="none", ecolor=line.get_color(),
                            elinewidth=0.6, capsize=1.5)
        if cats is not None:
            axes[1].set_xticks(range(len(cats)), cats)
        frac = t.replace("pct", "%").replace("p", ".")
        axes[0].set_ylabel(f"median rounds to {frac}")
        axes[1].set_ylabel("mean final distance (m)")
        axes[1].set_yscale("log")
        plain_log(axes[1], "y")
        axes[1].set_xlabel(key)
        axes[0].set_title(f"{data.meta.get('name')}: bands = 95% CI; missing = never",
                          loc="left")
        if len(groups) > 1:
            axes[0].legend(**OUTSIDE)
        fig.tight_layout()
        return save(fig, data.out, f"by_{key.replace('.', '_')}")


def plot_curves(data: SweepData) -> list[Path]:
    """Mean distance per round with the 5-95% band, one panel per value of the first key."""
    first = data.keys[0] if data.keys else None
    panels: dict[str, list[int]] = {}
    for row in data.cells:
        c = int(row["cell"])
        name = f"{first}={_fmt(data.cell_values(c)[first])}" if first else "all cells"
        panels.setdefault(name, []).append(c)
    if len(panels) > 6:
        panels = {"all cells": [int(r["cell"]) for r in data.cells]}
    with style() as plt:
        fig, axes = plt.subplots(len(panels), 1, figsize=(COLUMN_IN, 1.0 + 1.6 * len(panels)),
                                 sharex=True, squeeze=False)
        for ax, (title, cells) in zip(axes[:, 0], panels.items(), strict=True):
            for i, c in enumerate(cells):
                cur = data.curves[c]
                v = data.cell_values(c)
                label = ", ".join(f"{k.split('.')[-1]}={_fmt(v[k])}" for k in data.keys
                                  if k != first) or title
                line = ax.plot(cur["round"], cur["mean_distance_m"],
                               label=label if i < MAX_LINES else None)[0]
                ax.fill_between(cur["round"], cur["mean_distance_m_p5"],
                                cur["mean_distance_m_p95"], color=line.get_color(),
                                alpha=0.12, lw=0)
            ax.set_yscale("log")
            plain_log(ax, "y")
            ax.set_title(title, loc="left")
            ax.set_ylabel("mean distance (m)")
            if len(cells) > 1:
                ax.legend(**OUTSIDE)
        axes[-1, 0].set_xlabel("round (bands: 5-95% of runs)")
        fig.tight_layout()
        return save(fig, data.out, "curves")
