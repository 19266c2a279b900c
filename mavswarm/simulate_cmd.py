"""`mavswarm simulate`: Monte-Carlo of one mission into a run folder."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from mavswarm.mission import Mission
from mavswarm.montecarlo import SimResult, simulate
from mavswarm.progress import Progress
from mavswarm.report import atomic_dir, median_or_never, target_tag, write_csv, write_json


def run_simulate(mission: Mission, out: Path, runs: int | None, seed: int | None,
                 progress: bool = True, keep_trajectories: int = 1) -> dict:
    """Simulate `mission` and write its run folder: summary.json, rounds.csv, runs.csv,
    trajectories.csv / run_rounds.csv (the first `keep_trajectories` runs) and the figures."""
    runs = mission.runs if runs is None else runs
    seed = mission.seed if seed is None else seed
    with atomic_dir(out) as tmp:
        with Progress(mission.rounds, f"simulate {runs} runs", enabled=progress) as bar:
            res = simulate(mission, runs=runs, seed=seed, on_round=lambda _: bar.update(),
                           keep_trajectories=keep_trajectories)
        summary = write_sim(tmp, mission, res)
    return summary


def write_sim(tmp: Path, mission: Mission, res: SimResult) -> dict:
    """Write the outputs of one simulated mission into folder `tmp`."""
    from mavswarm.plots import redraw

    cum = res.cum_tx
    tag = target_tag(mission.metrics.fraction)
    write_csv(tmp / "rounds.csv",
              ["round", "mean_distance_m", "median_distance_m", "fraction_within", "tx_round",
               "tx_cumulative"],
              [[t, round(float(res.mean_m[t].mean()), 4), round(float(res.median_m[t].mean()), 4),
                round(float(res.within[t].mean()), 4), round(float(res.tx[t].mean()), 2),
                round(float(cum[t].mean()), 2)] for t in range(res.mean_m.shape[0])])
    write_csv(tmp / "runs.csv",
              ["run", "seed", f"rounds_to_{tag}", f"tx_to_{tag}", "final_mean_distance_m",
               "final_fraction_within", "total_tx"],
              [[r, res.seed, int(res.rounds_to_target[i]), int(res.tx_to_target[i]),
                round(float(res.mean_m[-1, i]), 4), round(float(res.within[-1, i]), 4),
                int(cum[-1, i])] for i, r in enumerate(res.run_ids)])
    kept = _write_trajectories(tmp, res)
    summary = {
        "mission": dataclasses.asdict(mission),
        "seed": res.seed,
        "runs": list(res.run_ids),
        "target_fraction": mission.metrics.fraction,
        "final_mean_distance_m": float(res.mean_m[-1].mean()),
        "final_fraction_within": float(res.within[-1].mean()),
        f"median_rounds_to_{tag}": median_or_never(res.rounds_to_target),
        f"median_tx_to_{tag}": median_or_never(res.tx_to_target),
        f"runs_reaching_{tag}": float((res.rounds_to_target >= 0).mean()),
        "trajectories_kept": kept,
        "note": f"rounds/tx to {mission.metrics.fraction:.0%} within "
                f"{mission.metrics.arrival_radius_m:g} m: -1 in runs.csv and null here mean "
                "never (null if half never)",
    }
    write_json(tmp / "summary.json", summary)
    redraw(tmp)
    return summary


def _write_trajectories(tmp: Path, res: SimResult) -> list[int]:
    """trajectories.csv (run, round, agent, x, y) and run_rounds.csv of the kept runs, each up
    to the last round it executed; returns the kept run indices."""
    traj = res.trajectories_m
    if traj is None or traj.shape[1] == 0:
        return []
    kept = list(res.run_ids[:traj.shape[1]])
    ends = res.last_round if res.last_round is not None else [traj.shape[0] - 1] * len(kept)
    cum = res.cum_tx

    with (tmp / "trajectories.csv").open("w") as f:
        f.write("run,round,agent,x_m,y_m\n")
        n = traj.shape[2]
        for k, run in enumerate(kept):
            t = np.repeat(np.arange(int(ends[k]) + 1), n)
            xy = traj[: int(ends[k]) + 1, k].reshape(-1, 2)
            rows = np.column_stack([np.full(t.size, run), t, np.tile(np.arange(n), t.size // n),
                                    xy.astype(np.float64)])
            np.savetxt(f, rows, fmt=["%d", "%d", "%d", "%.3f", "%.3f"], delimiter=",")
    write_csv(tmp / "run_rounds.csv",
              ["run", "round", "mean_distance_m", "median_distance_m", "fraction_within",
               "tx_round", "tx_cumulative"],
              [[run, t, round(float(res.mean_m[t, k]), 4), round(float(res.median_m[t, k]), 4),
                round(float(res.within[t, k]), 4), int(res.tx[t, k]), int(cum[t, k])]
               for k, run in enumerate(kept) for t in range(int(ends[k]) + 1)])
    return kept
