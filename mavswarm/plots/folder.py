"""`mavswarm plot RUN_DIR`: (re)draw every figure of an output folder from its CSV/JSON files.

The commands write their CSV/JSON first and then call `redraw` on the folder, so a figure
drawn at the end of a run and one redrawn later (after a style change) come from the same
files and the same code.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from mavswarm.plots.curves import Curve, convergence_figure, panels_figure, points_figure
from mavswarm.plots.maps import SCHEME_NAMES, Scene, save_maps
from mavswarm.plots.style import paper_style, save


class PlotError(ValueError):
    """A folder that cannot be drawn: names the folder and the missing or bad file."""


def read_table(path: Path) -> dict[str, np.ndarray]:
    """A CSV as columns; numeric columns as float arrays (empty cell = NaN), others as str."""
    try:
        with path.open(newline="") as f:
            rows = list(csv.reader(f))
    except OSError as exc:
        raise PlotError(f"{path}: cannot read ({exc.strerror})") from None
    if not rows:
        raise PlotError(f"{path}: empty file, expected a header row")
    header, body = rows[0], rows[1:]
    cols: dict[str, np.ndarray] = {}
    for j, name in enumerate(header):
        cells = [r[j] if j < len(r) else "" for r in body]
        try:
            cols[name] = np.array([float(c) if c != "" else np.nan for c in cells], dtype=float)
        except ValueError:
            cols[name] = np.array(cells, dtype=str)
    return cols


def read_numeric(path: Path) -> dict[str, np.ndarray]:
    """A numeric CSV (empty cell = NaN) as float columns, read in C where it has no gaps."""
    try:
        with path.open(newline="") as f:
            header = next(csv.reader(f), None)
            if header is None:
                raise PlotError(f"{path}: empty file, expected a header row")
            try:
                data = np.loadtxt(f, delimiter=",", ndmin=2)
            except ValueError:  # empty cells: the slow path
                f.seek(0)
                data = np.genfromtxt(f, delimiter=",", skip_header=1, filling_values=np.nan,
                                     ndmin=2)
    except OSError as exc:
        raise PlotError(f"{path}: cannot read ({exc.strerror})") from None
    if data.size == 0:
        return {name: np.zeros(0) for name in header}
    if data.shape[1] != len(header):
        raise PlotError(f"{path}: {data.shape[1]} columns, header names {len(header)}")
    return {name: data[:, j] for j, name in enumerate(header)}


def read_json(path: Path) -> dict:
    """A JSON object from `path` (PlotError if missing or not an object)."""
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise PlotError(f"{path}: cannot read ({exc.strerror})") from None
    except json.JSONDecodeError as exc:
        raise PlotError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise PlotError(f"{path}: expected a JSON object")
    return data


def _col(table: dict[str, np.ndarray], path: Path, *names: str) -> np.ndarray:
    for name in names:
        if name in table:
            return table[name]
    raise PlotError(f"{path}: no column {' or '.join(names)}")


def _mission_bits(mission: dict) -> tuple[tuple[float, float], tuple[float, float], float, float]:
    m = mission
    size = (float(m["map"]["width_m"]), float(m["map"]["height_m"]))
    spill = (float(m["spill"]["x_m"]), float(m["spill"]["y_m"]))
    return size, spill, float(m["metrics"]["arrival_radius_m"]), float(m["metrics"]["fraction"])


def _scheme_title(mission: dict) -> str:
    return f"{SCHEME_NAMES.get(mission['scheme']['kind'], mission['scheme']['kind'])}, " \
           f"N = {mission['agents']['count']}"


def traj_array(table: dict[str, np.ndarray], agent_col: str, n: int, rounds_max: int,
               where: Path) -> np.ndarray:
    """(T+1, n, 2) positions from long-format rows (round, agent, x_m, y_m); NaN if absent.

    Rounds must be integers in [0, rounds_max] and agents in [0, n): PlotError otherwise (a
    damaged or hostile file must not make us allocate without bound).
    """
    for col, hi in (("round", rounds_max), (agent_col, n - 1)):
        v = table.get(col)
        if v is None:
            raise PlotError(f"{where}: no column {col}")
        if v.size and not (np.all(np.isfinite(v)) and np.all(v == np.round(v))
                           and v.min() >= 0 and v.max() <= hi):
            raise PlotError(f"{where}: column {col} must hold integers 0..{hi}")
    rounds = table["round"].astype(int)
    agents = table[agent_col].astype(int)
    out = np.full((rounds.max() + 1 if rounds.size else 1, n, 2), np.nan)
    out[rounds, agents, 0] = table["x_m"]
    out[rounds, agents, 1] = table["y_m"]
    return out


def _limits(mission: dict, where: Path) -> tuple[int, int]:
    """(agents, rounds) of the mission in summary.json, checked to be sane."""
    n, t = mission["agents"]["count"], mission["rounds"]
    if not all(isinstance(v, int) and 1 <= v <= 10_000_000 for v in (n, t)) or n * t > 5e8:
        raise PlotError(f"{where}: mission agents.count {n!r} / rounds {t!r} out of range")
    return n, t


# ---- simulate -----------------------------------------------------------------------------
def draw_simulate(folder: Path, summary: dict, animation_frames: int = 120) -> list[Path]:
    """convergence (mean over runs), scenario / trajectory maps and animation of kept runs."""
    mission = summary["mission"]
    size, spill, radius, fraction = _mission_bits(mission)
    rounds = read_table(folder / "rounds.csv")
    runs = len(summary.get("runs", [])) or 1
    fig = convergence_figure(rounds["round"], rounds["mean_distance_m"],
                             rounds["median_distance_m"], rounds["fraction_within"], fraction,
                             radius, f"{mission['name']}: {_scheme_title(mission)}, "
                             f"mean of {runs} runs")
    paths = save(fig, folder, "convergence")
    traj_path, per_run_path = folder / "trajectories.csv", folder / "run_rounds.csv"
    if not traj_path.exists():
        return paths
    traj, per_run = read_numeric(traj_path), read_table(per_run_path)
    n, t_max = _limits(mission, folder / "summary.json")
    runs_kept = np.unique(traj["run"]) if "run" in traj else np.zeros(0)
    if runs_kept.size > 1000 or not np.all(np.isfinite(runs_kept)):
        raise PlotError(f"{traj_path}: column run must hold at most 1000 run indices")
    for k, run in enumerate(runs_kept.astype(int)):
        sel = traj["run"] == run
        xy = traj_array({c: v[sel] for c, v in traj.items()}, "agent", n, t_max, traj_path)
        mine = per_run["run"] == run
        order = np.argsort(per_run["round"][mine])
        scene = Scene(size, spill, radius, xy, per_run["fraction_within"][mine][order],
                      per_run["tx_cumulative"][mine][order], mission["scheme"]["kind"],
                      f"{mission['name']}, run {run} (seed {summary.get('seed', '?')})")
        if k == 0:
            paths += save_maps(scene, folder, animation_frames)
        else:
            from mavswarm.plots.maps import trajectory_figure

            paths += save(trajectory_figure(scene), folder, f"trajectory_map_run{run}")
    return paths


# ---- live run -----------------------------------------------------------------------------
LIVE_PARTS = ("convergence", "maps", "animation")  # draw_live's independent parts


def draw_live(folder: Path, summary: dict, animation_frames: int = 120,
              parts: tuple[str, ...] = LIVE_PARTS) -> list[Path]:
    """convergence, scenario / trajectory maps and animation of a live run folder (`parts`
    picks some of them: each part reads the files on its own, so parts can be drawn apart,
    e.g. in parallel processes by `plots.workers`)."""
    mission = summary["mission"]
    size, spill, radius, fraction = _mission_bits(mission)
    path = folder / "rounds.csv"
    rounds = read_table(path)
    if rounds["round"].size == 0:
        return []
    mode = summary.get("vehicles_mode", "live")
    paths: list[Path] = []
    if "convergence" in parts:
        title = f"{mission['name']}: live ({mode}), {_scheme_title(mission)}"
        fig = convergence_figure(rounds["round"], _col(rounds, path, "mean_m"),
                                 _col(rounds, path, "median_m"), _col(rounds, path, "within"),
                                 fraction, radius, title)
        paths += save(fig, folder, "convergence")
    if "maps" not in parts and ("animation" not in parts or animation_frames <= 0):
        return paths
    traj = read_numeric(folder / "trajectories.csv")
    if traj["round"].size == 0:
        return paths
    n, t_max = _limits(mission, folder / "summary.json")
    xy = traj_array(traj, "vehicle", n, t_max, folder / "trajectories.csv")
    t = rounds["round"]
    keep = np.isfinite(t) & (t >= 0) & (t < xy.shape[0])
    within = np.full(xy.shape[0], np.nan)
    tx = np.zeros(xy.shape[0])
    within[t[keep].astype(int)] = _col(rounds, path, "within")[keep]
    tx[t[keep].astype(int)] = _col(rounds, path, "model_tx_cum")[keep]
    scene = Scene(size, spill, radius, xy, within, tx, mission["scheme"]["kind"],
                  f"{mission['name']}, live ({mode})")
    return paths + save_maps(scene, folder, animation_frames if "animation" in parts else 0,
                             maps="maps" in parts)


# ---- experiments --------------------------------------------------------------------------
def _rounds_col(summary_table: dict[str, np.ndarray], what: str) -> np.ndarray:
    names = [c for c in summary_table if c.startswith(f"median_{what}_to_")]
    if not names:
        raise PlotError(f"summary.csv: no median_{what}_to_* column")
    return summary_table[names[0]]


def _setting_curves(curves: dict[str, np.ndarray], groups: tuple[str, ...], x_col: str,
                    dashed: str = "", colors: dict[str, str] | None = None) -> list[Curve]:
    out = []
    seen: list[tuple[str, str]] = []
    for g, s in zip(curves["group"], curves["setting"], strict=True):
        if g in groups and (g, s) not in seen:
            seen.append((g, s))
    for g, s in seen:
        sel = (curves["group"] == g) & (curves["setting"] == s)
        order = np.argsort(curves["round"][sel])
        label = s.split(" ", 1)[1] if colors and " " in s else s
        out.append(Curve(label, curves[x_col][sel][order], curves["mean_distance_m"][sel][order],
                         "--" if g == dashed else "-",
                         (colors or {}).get(label)))
    return out


def draw_experiment(folder: Path, summary: dict) -> list[Path]:
    """The figures of `mavswarm experiment NAME` from curves.csv / summary.csv."""
    name = summary["experiment"]
    curves = read_table(folder / "curves.csv")
    table = read_table(folder / "summary.csv")
    agents = sorted({int(s["agents"]) for s in summary.get("settings", [])})
    n_txt = f"N = {agents[0]}" if len(agents) == 1 else "N per curve"
    runs = summary.get("runs", "?")
    ylabel = "mean distance to spill (m)"
    if name == "d2d-vs-bs":
        fig = panels_figure(
            [(f"D2D (radius r), {n_txt}", _setting_curves(curves, ("D2D", "DT"), "round", "DT")),
             (f"BS (K inquiries), {n_txt}", _setting_curves(curves, ("BS", "DT"), "round", "DT"))],
            "round", ylabel, f"Convergence by networking scheme ({runs} runs)")
        return save(fig, folder, "d2d_vs_bs")
    if name == "bs-vs-dt":
        paths = []
        budget = _budget(summary)
        colors = {f"I={n}": f"C{k}" for k, n in enumerate(agents)}
        for kind in ("total", "per round"):
            fig = panels_figure(
                [(f"BS, {kind} budget {budget}",
                  _setting_curves(curves, (f"{kind}: BS",), "mean_cum_tx", colors=colors)),
                 (f"DT, {kind} budget {budget}",
                  _setting_curves(curves, (f"{kind}: DT",), "mean_cum_tx", colors=colors))],
                "radio transmissions used", ylabel,
                f"BS vs DT by swarm size I ({runs} runs)", logx=True, shared_legend=True)
            paths += save(fig, folder, f"comparison_bs_dt_{kind.replace(' ', '_')}")
        return paths
    if name == "loss":
        return save(_loss_figure(table, summary, n_txt, runs), folder, "loss")
    raise PlotError(f"{folder}: unknown experiment {name!r}")


def _budget(summary: dict) -> str:
    caps = {s["scheme"].get("budget_total") or s["scheme"].get("budget_per_round")
            for s in summary.get("settings", [])}
    caps.discard(None)
    return ", ".join(str(c) for c in sorted(caps)) or "none"


def _loss_figure(table: dict[str, np.ndarray], summary: dict, n_txt: str, runs: object):
    fraction = summary.get("fraction", 0.9)
    radius = summary.get("arrival_radius_m", 10.0)
    groups = list(dict.fromkeys(table["group"]))
    series = [Curve(g, table["x"][table["group"] == g], np.array([]), "o-") for g in groups]
    rounds, txs = _rounds_col(table, "rounds"), _rounds_col(table, "tx")
    values = [[rounds[table["group"] == g] for g in groups],
              [txs[table["group"] == g] for g in groups]]
    target = f"{fraction:.0%} within {radius:g} m"
    return points_figure(
        [(f"rounds to {target}", "median rounds", False),
         (f"transmissions to {target}", "median transmissions", True)],
        series, values, "per-transmission loss probability",
        f"Lossy links, {n_txt} ({runs} runs; no point = never)")


# ---- dispatch -----------------------------------------------------------------------------
def sweep_redraw() -> Callable[[Path], list[Path]] | None:
    """The sweep module's redraw-from-files function (`mavswarm.sweeps.plots.plot_sweep`),
    or None where that module is not installed."""
    try:
        from mavswarm.sweeps.plots import plot_sweep  # type: ignore[import-not-found]
    except ImportError:
        return None
    return plot_sweep


def folder_kind(summary: dict) -> str:
    """'live', 'simulate' or 'experiment' from a folder's summary.json."""
    if summary.get("kind") == "live":
        return "live"
    if "experiment" in summary:
        return "experiment"
    if "mission" in summary:
        return "simulate"
    raise PlotError("summary.json: not a run, simulate or experiment summary")


def redraw(folder: Path, animation_frames: int = 120,
           parts: tuple[str, ...] = LIVE_PARTS) -> list[Path]:
    """Draw every figure of output folder `folder` from its files; returns the files written.
    A live run's folder draws only `parts` (of LIVE_PARTS)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise PlotError(f"{folder}: not a folder")
    if (folder / "sweep.json").exists():  # a sweep folder: its module draws it
        draw = sweep_redraw()
        if draw is None:
            raise PlotError(f"{folder}: a sweep folder, and the sweep module is not installed")
        return draw(folder)
    summary = read_json(folder / "summary.json")
    kind = folder_kind(summary)
    try:
        with paper_style():
            if kind == "live":
                return draw_live(folder, summary, animation_frames, parts)
            if kind == "experiment":
                return draw_experiment(folder, summary)
            return draw_simulate(folder, summary, animation_frames)
    except PlotError:
        raise
    except KeyError as exc:
        raise PlotError(f"{folder}: summary.json or a CSV lacks {exc}") from None
    except (TypeError, ValueError, IndexError) as exc:  # a damaged file, never a traceback
        raise PlotError(f"{folder}: cannot draw from its files ({exc})") from None
