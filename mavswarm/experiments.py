"""The paper's experiments (Sec. IV) and the loss sweep beyond it, as sweep files.

Each experiment is `missions/sweeps/NAME.yaml`, run by the sweep machinery (Dask, per-run rows,
confidence intervals, resume); this module adds the paper's figure layouts, drawn from the
sweep folder's CSV files with bands: 5-95% of runs around curves, 95% CIs around medians.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

import numpy as np
import yaml

from mavswarm.plots.style import plain_log
from mavswarm.sweeps.plots import COLUMN_IN, OUTSIDE, SweepData, save, style

SWEEPS_DIR = Path(__file__).resolve().parents[1] / "missions" / "sweeps"
EXPERIMENTS = ("d2d-vs-bs", "bs-vs-dt", "loss")


def sweep_file(name: str) -> Path:
    """The sweep file of experiment `name`."""
    return SWEEPS_DIR / f"{name}.yaml"


def run_experiment(name: str, out: Path | None, runs: int | None = None,
                   seed: int | None = None, *, scheduler: str | None = None,
                   workers: int | None = None, progress: bool = True,
                   cluster: str = "auto") -> object:
    """Run (or resume) experiment `name` into folder `out`; return the SweepResult."""
    from mavswarm.sweeps.engine import sweep
    from mavswarm.sweeps.spec import SweepError, parse_sweep

    path = sweep_file(name)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise SweepError(f"{path}: cannot read the sweep file ({exc.strerror})") from None
    if seed is not None:
        data["seed"] = seed
    sw = parse_sweep(data, base_dir=path.parent, runs=runs)
    if out is None:
        from mavswarm.report import default_out

        out = default_out(name)
    return sweep(sw, out, scheduler=scheduler, workers=workers, progress=progress,
                 cluster=cluster)


def run_experiment_command(args: argparse.Namespace) -> int:
    """`mavswarm experiment NAME`: exit 0, 2 (bad input), 130 / 143 (interrupted)."""
    from mavswarm.sweeps.cli import report_run
    from mavswarm.sweeps.engine import SweepInterrupted

    return report_run(lambda: run_experiment(args.name, args.out, args.runs, args.seed,
                                       scheduler=args.scheduler, workers=args.workers,
                                       progress=not args.quiet, cluster=args.cluster),
                      SweepInterrupted)


def _kind(data: SweepData, cell: int) -> str:
    return str(data.cell_values(cell)["scheme.kind"])


def _curve(ax, data: SweepData, cell: int, x: np.ndarray | None, label: str,
           style_: str = "-") -> None:
    cur = data.curves[cell]
    xs = cur["round"] if x is None else x
    keep = xs > 0  # log axes start after round 0 / the first transmission
    line = ax.plot(xs[keep], cur["mean_distance_m"][keep], style_, label=label)[0]
    ax.fill_between(xs[keep], cur["mean_distance_m_p5"][keep], cur["mean_distance_m_p95"][keep],
                    color=line.get_color(), alpha=0.12, lw=0)


def plot_d2d_vs_bs(data: SweepData) -> list[Path]:
    """Fig. d2d_vs_bs: (a) D2D by radius r, (b) BS by K; DT dashed in both; 5-95% bands."""
    cells = [int(r["cell"]) for r in data.cells]
    dt = [c for c in cells if _kind(data, c) == "dt"]
    with style() as plt:
        fig, axes = plt.subplots(2, 1, figsize=(COLUMN_IN, 4.6), sharex=True, sharey=True)
        for ax, kind, title in ((axes[0], "d2d", "(a) D2D solution"),
                                (axes[1], "bs", "(b) Classical cellular solution")):
            for c in cells:
                if _kind(data, c) == kind:
                    v = data.cell_values(c)
                    label = (f"r = {v['scheme.radius_m']:g} m" if kind == "d2d"
                             else f"K = {v['scheme.k']}")
                    _curve(ax, data, c, None, label)
            for c in dt:
                _curve(ax, data, c, None, "DT", "k--")
            ax.set_yscale("log")
            plain_log(ax, "y")
            ax.set_title(title, loc="left")
            ax.set_ylabel("mean distance to spill (m)")
            ax.legend(**OUTSIDE)
        axes[1].set_xlabel("round (bands: 5-95% of runs)")
        fig.tight_layout()
        return save(fig, data.out, "d2d_vs_bs")


def plot_bs_vs_dt(data: SweepData) -> list[Path]:
    """Fig. comparison_bs_dt, per budget kind: (a) BS, (b) DT by swarm size I, vs the
    transmissions used; 5-95% bands."""
    files = []
    cells = [int(r["cell"]) for r in data.cells]
    for budget, stem in (("scheme.budget_total", "total"),
                         ("scheme.budget_per_round", "per_round")):
        chosen = [c for c in cells if data.cell_values(c).get(budget) is not None]
        if not chosen:
            continue
        with style() as plt:
            fig, axes = plt.subplots(2, 1, figsize=(COLUMN_IN, 4.6), sharex=True, sharey=True)
            for ax, kind, title in ((axes[0], "bs", "(a) Classical cellular solution"),
                                    (axes[1], "dt", "(b) Enhanced with massive twinning")):
                for c in chosen:
                    if _kind(data, c) == kind:
                        n = data.cell_values(c)["agents.count"]
                        _curve(ax, data, c, data.curves[c]["mean_cum_tx"], f"I = {n}")
                ax.set_xscale("log")
                plain_log(ax, "x")
                ax.set_yscale("log")
                plain_log(ax, "y")
                ax.set_title(f"{title}, budget {stem.replace('_', ' ')}", loc="left")
                ax.set_ylabel("mean distance to spill (m)")
                ax.legend(**OUTSIDE)
            axes[1].set_xlabel("radio transmissions used (mean over runs)")
            fig.tight_layout()
            files += save(fig, data.out, f"comparison_bs_dt_{stem}")
    return files


def plot_loss(data: SweepData) -> list[Path]:
    """Loss: median rounds and transmissions to the target vs loss, per scheme, 95% CIs."""
    t = data.target
    groups: dict[str, list[dict[str, str]]] = {}
    for row in data.cells:
        v = data.cell_values(int(row["cell"]))
        kind = v["scheme.kind"]
        label = {"dt": "DT", "bs": f"BS K={v['scheme.k']}",
                 "d2d": f"D2D r={v['scheme.radius_m']:g} m"}[kind]
        groups.setdefault(label, []).append(row)
    frac = t.replace("pct", "%").replace("p", ".")
    with style() as plt:
        fig, axes = plt.subplots(2, 1, figsize=(COLUMN_IN, 4.2), sharex=True)
        for label, rows in groups.items():
            x = np.array([data.cell_values(int(r["cell"]))["scheme.channel.loss"] for r in rows])
            order = np.argsort(x)
            for ax, col in ((axes[0], f"rounds_to_{t}_median"), (axes[1], f"tx_to_{t}_median")):
                y, lo, hi = (np.array([data.column(rows[j], c) for j in order])
                             for c in (col, f"{col}_lo", f"{col}_hi"))
                y, lo, hi = (np.where(np.isfinite(a), a, np.nan) for a in (y, lo, hi))
                line = ax.plot(x[order], y, "o-", label=label)[0]
                ax.fill_between(x[order], lo, hi, color=line.get_color(), alpha=0.15, lw=0)
        axes[0].set_ylabel(f"median rounds to {frac}")
        axes[1].set_ylabel(f"median transmissions to {frac}")
        axes[1].set_yscale("log")
        plain_log(axes[1], "y")
        axes[1].set_xlabel("per-transmission loss probability")
        axes[0].set_title("Lossy links, 50 agents (bands: 95% CI; missing = never)", loc="left")
        axes[0].legend(**OUTSIDE)
        fig.tight_layout()
        return save(fig, data.out, "loss")


PLOTS: dict[str, Callable[[SweepData], list[Path]]] = {
    "d2d-vs-bs": plot_d2d_vs_bs, "bs-vs-dt": plot_bs_vs_dt, "loss": plot_loss,
}
