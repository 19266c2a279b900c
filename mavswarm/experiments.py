"""The paper's experiments (Sec. IV) and the loss sweep beyond it, with CSV/JSON/PNG outputs."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from mavswarm.core.channel import ChannelConfig
from mavswarm.mission import AgentsSpec, MetricsSpec, Mission
from mavswarm.montecarlo import SimResult, simulate
from mavswarm.progress import Progress
from mavswarm.report import atomic_dir, median_or_never, target_tag, write_csv, write_json


@dataclass(frozen=True)
class Setting:
    """One curve of an experiment: a label, a group (plot panel) and its mission."""

    label: str
    group: str
    mission: Mission
    x: float = 0.0


BASE = Mission(name="paper", rounds=300, metrics=MetricsSpec(stop_at_fraction=False))


def _with(m: Mission, agents: int | None = None, **scheme: object) -> Mission:
    new = replace(m, scheme=replace(m.scheme, **scheme))
    return replace(new, agents=AgentsSpec(agents)) if agents else new


def d2d_vs_bs_settings() -> list[Setting]:
    """Fig. d2d_vs_bs: 50 agents; D2D r in {10,25,50,100,200} m, BS K in {1,2,5,10,49}, DT."""
    out = [Setting(f"D2D r={r} m", "D2D", _with(BASE, 50, kind="d2d", radius_m=float(r)), r)
           for r in (10, 25, 50, 100, 200)]
    out += [Setting(f"BS K={k}", "BS", _with(BASE, 50, kind="bs", k=k), k)
            for k in (1, 2, 5, 10, 49)]
    out.append(Setting("DT", "DT", _with(BASE, 50, kind="dt")))
    return out


def bs_vs_dt_settings(budget: int = 1000) -> list[Setting]:
    """Fig. comparison_bs_dt: I in {5..200}, budget 1000 transmissions, total and per round.

    Total budget: BS K=1 (4I per round, the cheapest BS round), DT 2I per round, each until
    the next round would exceed the budget. Per-round budget: BS K = min(I-1, floor(cap/4I))
    (one inquiry for floor(cap/4) random agents if not one each fits), DT serves up to cap/2.
    """
    out = []
    for n in (5, 10, 20, 50, 100, 200):
        out.append(Setting(f"BS I={n}", "total: BS", _with(BASE, n, kind="bs", k=1,
                                                           budget_total=budget), n))
        out.append(Setting(f"DT I={n}", "total: DT", _with(BASE, n, kind="dt",
                                                           budget_total=budget), n))
        out.append(Setting(f"BS I={n}", "per round: BS", _with(BASE, n, kind="bs", k=None,
                                                               budget_per_round=budget), n))
        out.append(Setting(f"DT I={n}", "per round: DT", _with(BASE, n, kind="dt",
                                                               budget_per_round=budget), n))
    return out


def loss_settings() -> list[Setting]:
    """DT vs BS (K=1) vs D2D (r=200 m) as the per-transmission loss grows from 0 to 0.5."""
    out = []
    for loss in (0.0, 0.1, 0.2, 0.3, 0.4, 0.5):
        ch = ChannelConfig(loss=loss)
        out.append(Setting(f"DT loss={loss}", "DT", _with(BASE, 50, kind="dt", channel=ch), loss))
        out.append(Setting(f"BS K=1 loss={loss}", "BS K=1",
                           _with(BASE, 50, kind="bs", k=1, channel=ch), loss))
        out.append(Setting(f"D2D r=200 m loss={loss}", "D2D r=200 m",
                           _with(BASE, 50, kind="d2d", radius_m=200.0, channel=ch), loss))
    return out


EXPERIMENTS: dict[str, tuple[Callable[[], list[Setting]], int]] = {
    "d2d-vs-bs": (d2d_vs_bs_settings, 300),
    "bs-vs-dt": (bs_vs_dt_settings, 50),
    "loss": (loss_settings, 100),
}


def run_experiment(name: str, out: Path, runs: int | None = None, seed: int = 0,
                   progress: bool = True) -> dict:
    """Run experiment `name` into folder `out`; return its summary."""
    from mavswarm.plots import redraw

    make, default_runs = EXPERIMENTS[name]
    settings = make()
    runs = default_runs if runs is None else runs
    with atomic_dir(out) as tmp:
        results = _run_all(settings, runs, seed, progress)
        summary = _write_outputs(tmp, name, settings, results, runs, seed)
        redraw(tmp)
    return summary


def _run_all(settings: list[Setting], runs: int, seed: int, progress: bool) -> list[SimResult]:
    total = sum(s.mission.rounds for s in settings)
    results = []
    with Progress(total, f"{len(settings)} settings", enabled=progress) as bar:
        for s in settings:
            status = s.group + " " + s.label
            results.append(simulate(s.mission, runs=runs, seed=seed,
                                    on_round=lambda _, st=status: bar.update(status=st)))
    return results


def setting_row(s: Setting, r: SimResult) -> list[object]:
    """One summary row: final mean distance, within fraction, medians to the target."""
    return [s.group, s.label, s.x, round(float(r.mean_m[-1].mean()), 3),
            round(float(r.within[-1].mean()), 4), median_or_never(r.rounds_to_target),
            median_or_never(r.tx_to_target), round(float((r.rounds_to_target >= 0).mean()), 4),
            int(np.median(r.cum_tx[-1]))]


TAG = target_tag(BASE.metrics.fraction)  # every experiment scores BASE's target fraction
SUMMARY_HEADER = ["group", "setting", "x", "final_mean_distance_m", "final_fraction_within",
                  f"median_rounds_to_{TAG}", f"median_tx_to_{TAG}", f"runs_reaching_{TAG}",
                  "median_total_tx"]


def _write_outputs(tmp: Path, name: str, settings: list[Setting], results: list[SimResult],
                   runs: int, seed: int) -> dict:
    rows = [setting_row(s, r) for s, r in zip(settings, results, strict=True)]
    write_csv(tmp / "summary.csv", SUMMARY_HEADER, rows)
    curve_rows = []
    for s, r in zip(settings, results, strict=True):
        cum = r.cum_tx.mean(axis=1)
        for t in range(r.mean_m.shape[0]):
            curve_rows.append([s.group, s.label, t, round(float(r.mean_m[t].mean()), 4),
                               round(float(r.median_m[t].mean()), 4),
                               round(float(r.within[t].mean()), 4), round(float(cum[t]), 1)])
    write_csv(tmp / "curves.csv", ["group", "setting", "round", "mean_distance_m",
                                   "median_distance_m", "fraction_within", "mean_cum_tx"],
              curve_rows)
    summary = {
        "experiment": name, "runs": runs, "seed": seed,
        "fraction": BASE.metrics.fraction, "arrival_radius_m": BASE.metrics.arrival_radius_m,
        "seeding": "run r uses SeedSequence(seed, spawn_key=(r, stream, shape)); runs 0..runs-1",
        "settings": [{"group": s.group, "label": s.label,
                      "scheme": dataclasses.asdict(s.mission.scheme),
                      "agents": s.mission.agents.count, "rounds": s.mission.rounds,
                      "pso": dataclasses.asdict(s.mission.pso)} for s in settings],
        "results": [dict(zip(SUMMARY_HEADER, row, strict=True)) for row in rows],
    }
    write_json(tmp / "summary.json", summary)
    return summary
