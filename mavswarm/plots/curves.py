"""Convergence curves: one mission (simulate / run) and the paper's experiments."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from mavswarm.plots.style import COLUMN_IN, figure, legend_outside, plain_log


@dataclass(frozen=True)
class Curve:
    """One line: label, x, y, and its style."""

    label: str
    x: np.ndarray
    y: np.ndarray
    style: str = "-"
    color: str | None = None


def convergence_figure(rounds: np.ndarray, mean_m: np.ndarray, median_m: np.ndarray,
                       within: np.ndarray, fraction: float, radius_m: float, title: str):
    """Distance to the spill (log) and fraction within the radius per round, stacked."""
    fig = figure(COLUMN_IN, 3.6)
    top, bottom = fig.subplots(2, 1, sharex=True)
    top.plot(rounds, mean_m, label="mean")
    top.plot(rounds, median_m, "--", label="median")
    top.set_yscale("log")
    top.set_ylabel("distance to spill (m)")
    plain_log(top)
    legend_outside(top, "above", ncol=2)
    bottom.plot(rounds, within, c="tab:green", label="within radius")
    bottom.axhline(fraction, ls=":", c="k", lw=0.8, label=f"target {fraction:.0%}")
    bottom.set_ylim(-0.02, 1.02)
    bottom.set_ylabel(f"fraction within {radius_m:g} m")
    bottom.set_xlabel("round")
    legend_outside(bottom, "above", ncol=2)
    fig.suptitle(title)
    return fig


def panels_figure(panels: Sequence[tuple[str, Sequence[Curve]]], xlabel: str, ylabel: str,
                  title: str, logx: bool = False, logy: bool = True, shared_legend: bool = False,
                  panel_height_in: float = 1.75):
    """Panels stacked in one IEEE column (the paper's sub-figure layout), legends outside.

    With `shared_legend` one legend below all panels (the same labels in each), else one
    legend right of each panel.
    """
    fig = figure(COLUMN_IN, panel_height_in * len(panels) + 0.55)
    axes = fig.subplots(len(panels), 1, sharex=True, sharey=True, squeeze=False)[:, 0]
    for k, (ax, (name, curves)) in enumerate(zip(axes, panels, strict=True)):
        for c in curves:
            x, y = np.asarray(c.x, float), np.asarray(c.y, float)
            keep = (x > 0) if logx else np.ones(x.shape, bool)  # a log axis starts after 0
            # the last point marked: where a curve ends (a budget) shows even if it is short
            ax.plot(x[keep], y[keep], c.style, label=c.label, color=c.color, marker="o",
                    ms=2.5, markevery=[-1] if keep.any() else None)
        ax.set_title(f"({chr(ord('a') + k)}) {name}")
        ax.set_ylabel(ylabel)
        if logy:
            ax.set_yscale("log")
        if logx:
            ax.set_xscale("log")
        if not shared_legend:
            legend_outside(ax)
    axes[-1].set_xlabel(xlabel)
    for ax in axes:
        if logy:
            plain_log(ax, "y")
        if logx:
            plain_log(ax, "x")
    if shared_legend:
        handles, labels = axes[0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="outside lower center", ncol=min(len(labels), 3))
    fig.suptitle(title)
    return fig


def points_figure(panels: Sequence[tuple[str, str, bool]], series: Sequence[Curve],
                  values: Sequence[Sequence[np.ndarray]], xlabel: str, title: str):
    """Side-by-side panels of y(x) points (one per metric), one shared legend above.

    `panels`: (panel title, y label, log y); `values[k][j]`: series j's y values in panel k.
    """
    fig = figure(COLUMN_IN, 1.45 * len(panels) + 0.9)
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    for k, (ax, (name, ylabel, logy)) in enumerate(zip(axes, panels, strict=True)):
        for s, y in zip(series, values[k], strict=True):
            ax.plot(s.x, y, s.style, label=s.label, color=s.color)
        ax.set_title(f"({chr(ord('a') + k)}) {name}")
        ax.set_ylabel(ylabel)
        if logy:
            ax.set_yscale("log")
            plain_log(ax, "y")
    axes[-1].set_xlabel(xlabel)
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=min(len(labels), 3))
    fig.suptitle(title)
    return fig
