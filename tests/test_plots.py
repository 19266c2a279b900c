"""Figures: every figure PNG (>= 200 dpi) + PDF at one or two IEEE column widths, legends off
the data, readable log ticks, titles naming scheme and N; maps and an animation from kept
trajectories; `mavswarm plot` redraws a folder from its files alone."""

from __future__ import annotations

import csv
import json
import re
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from mavswarm.mission import parse_mission
from mavswarm.montecarlo import simulate
from mavswarm.plots import COLUMN_IN, DOUBLE_IN, redraw
from mavswarm.plots.maps import Scene, frame_rounds, scenario_figure, trajectory_figure
from mavswarm.plots.style import FigureLayoutWarning, layout_problems, paper_style, pyplot, si

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.timeout(300)


def mavswarm(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mavswarm", *args], capture_output=True,
                          text=True, timeout=280, cwd=ROOT)


SMALL = """name: small
seed: 4
rounds: 60
agents: {count: 12}
scheme: {kind: bs, k: 2}
metrics: {stop_at_fraction: true}
"""


@pytest.fixture(scope="module")
def sim_dir(tmp_path_factory) -> Path:
    base = tmp_path_factory.mktemp("sim")
    (base / "m.yaml").write_text(SMALL)
    out = base / "out"
    r = mavswarm("simulate", str(base / "m.yaml"), "--runs", "4", "--keep-trajectories", "2",
                 "--out", str(out), "--quiet")
    assert r.returncode == 0, r.stderr
    return out


def _check_figure_files(folder: Path, stems: list[str]) -> None:
    for stem in stems:
        png, pdf = folder / f"{stem}.png", folder / f"{stem}.pdf"
        data = pdf.read_bytes()
        assert data[:5] == b"%PDF-", stem
        box = re.search(rb"/MediaBox \[ *0 +0 +([\d.]+) +([\d.]+) *\]", data)
        assert box and min(abs(float(box[1]) - 72 * w) for w in (COLUMN_IN, DOUBLE_IN)) < 1
        assert b"/FontFile2" in data  # TrueType fonts embedded (no Type 3)
        with Image.open(png) as im:
            dpi = im.info["dpi"][0]
            assert dpi >= 200, (stem, dpi)
            width_in = im.size[0] / dpi
            assert min(abs(width_in - COLUMN_IN), abs(width_in - DOUBLE_IN)) < 0.02, (stem,
                                                                                   width_in)


def test_simulate_writes_maps_animation_and_paper_figures(sim_dir: Path) -> None:
    _check_figure_files(sim_dir, ["convergence", "scenario_map", "trajectory_map",
                                  "trajectory_map_run1"])
    rows = list(csv.DictReader((sim_dir / "trajectories.csv").open()))
    assert {r["run"] for r in rows} == {"0", "1"}  # K = 2 of 4 runs kept
    per_run = list(csv.DictReader((sim_dir / "run_rounds.csv").open()))
    last = max(int(r["round"]) for r in per_run if r["run"] == "0")
    assert len([r for r in rows if r["run"] == "0"]) == 12 * (last + 1)
    with Image.open(sim_dir / "animation.gif") as gif:
        assert gif.n_frames == len(frame_rounds(last, 120)) and gif.n_frames > 5
        first = np.asarray(gif.convert("RGB"))
        gif.seek(gif.n_frames - 1)
        assert not np.array_equal(first, np.asarray(gif.convert("RGB")))  # the swarm moved
    summary = json.loads((sim_dir / "summary.json").read_text())
    assert summary["trajectories_kept"] == [0, 1]


def test_keep_trajectories_memory_is_bounded_by_k_not_runs() -> None:
    m = parse_mission(yaml_load(SMALL))
    res = simulate(m, runs=6, seed=1, keep_trajectories=2)
    assert res.trajectories_m.shape == (m.rounds + 1, 2, 12, 2)
    assert res.trajectories_m.dtype == np.float32
    assert simulate(m, runs=6, seed=1).trajectories_m is None  # default: none kept
    # the kept positions are the runs' own: run 0's last kept position is its final one
    end = int(res.last_round[0])
    assert np.allclose(res.trajectories_m[end, 0], res.final_pos_m[0], atol=1e-3)


def yaml_load(text: str) -> dict:
    import yaml

    return yaml.safe_load(text)


def test_plot_redraws_a_folder_from_its_files(sim_dir: Path, tmp_path: Path) -> None:
    copy = tmp_path / "copy"
    shutil.copytree(sim_dir, copy)
    before = (copy / "trajectory_map.png").stat().st_size
    for p in [*copy.glob("*.png"), *copy.glob("*.pdf"), *copy.glob("*.gif")]:
        p.unlink()
    r = mavswarm("plot", str(copy), "--frames", "10", "--quiet")
    assert r.returncode == 0, r.stderr
    from matplotlib import animation

    mp4 = animation.writers.is_available("ffmpeg")
    assert r.stdout.startswith(f"redrew {9 + mp4} files")  # 4 figures x (PNG, PDF) + GIF
    _check_figure_files(copy, ["convergence", "scenario_map", "trajectory_map"])
    assert abs((copy / "trajectory_map.png").stat().st_size - before) < 0.05 * before
    with Image.open(copy / "animation.gif") as gif:
        assert gif.n_frames == 10


def test_plot_refuses_a_folder_that_is_not_an_output(tmp_path: Path) -> None:
    r = mavswarm("plot", str(tmp_path))
    assert r.returncode == 2 and "summary.json" in r.stderr
    (tmp_path / "summary.json").write_text("[1, 2]")
    r = mavswarm("plot", str(tmp_path))
    assert r.returncode == 2 and "expected a JSON object" in r.stderr


def test_plot_refuses_damaged_files_naming_them(sim_dir: Path, tmp_path: Path) -> None:
    copy = tmp_path / "copy"
    shutil.copytree(sim_dir, copy)
    traj = copy / "trajectories.csv"
    traj.write_text("run,round,agent,x_m,y_m\n0,1000000000000,0,1.0,2.0\n")
    r = mavswarm("plot", str(copy), "--frames", "0")
    assert r.returncode == 2 and "trajectories.csv" in r.stderr and "round" in r.stderr
    traj.write_text("run,round,agent,x_m,y_m\n0,0,nan,1.0,2.0\n")
    r = mavswarm("plot", str(copy), "--frames", "0")
    assert r.returncode == 2 and "agent" in r.stderr
    (copy / "rounds.csv").write_text("round,mean_distance_m\n0,oops\n")
    r = mavswarm("plot", str(copy), "--frames", "0")
    assert r.returncode == 2 and "Traceback" not in r.stderr


def test_every_figure_keeps_the_paper_rules(sim_dir: Path, tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    """Redraw with layout warnings as errors: width, legends off the data, fonts, log ticks."""
    monkeypatch.setenv("MAVSWARM_CHECK_FIGURES", "1")
    out = tmp_path / "exp"
    r = mavswarm("experiment", "bs-vs-dt", "--runs", "2", "--out", str(out), "--quiet")
    assert r.returncode == 0, r.stderr
    _check_figure_files(out, ["comparison_bs_dt_total", "comparison_bs_dt_per_round"])
    with warnings.catch_warnings():
        warnings.simplefilter("error", FigureLayoutWarning)
        redraw(out)
        redraw(sim_dir, animation_frames=0)


def test_layout_check_catches_a_legend_on_the_data_and_exponent_ticks() -> None:
    plt = pyplot()
    with paper_style():
        fig = plt.figure(figsize=(5.0, 3.0))
        ax = fig.add_subplot()
        ax.plot([1, 10, 100], [1, 1000, 1e5], label="a")
        ax.set_yscale("log")
        ax.legend(loc="center")
        problems = layout_problems(fig)
        plt.close(fig)
    assert any("width" in p for p in problems)
    assert any("legend over the data" in p for p in problems)
    assert any("log y axis" in p for p in problems)  # matplotlib's default 10^k labels


def test_tick_labels_are_plain_numbers() -> None:
    assert [si(v) for v in (1, 20, 500, 1000, 20000, 1e6)] == ["1", "20", "500", "1k", "20k",
                                                                "1M"]


def _scene(n: int = 7) -> Scene:
    rng = np.random.default_rng(0)
    xy = np.cumsum(rng.normal(0, 5, (11, n, 2)), axis=0) + [300.0, 200.0]
    return Scene((640.0, 600.0), (400.0, 300.0), 10.0, xy, np.linspace(0, 1, 11),
                 np.arange(11) * 14.0, "d2d", "test")


def test_map_titles_name_scheme_and_n() -> None:
    with paper_style():
        for make in (scenario_figure, trajectory_figure):
            fig = make(_scene())
            titles = " ".join([fig.get_suptitle()] + [a.get_title() for a in fig.axes])
            assert "D2D" in titles and "N = 7" in titles, titles
            assert layout_problems(fig) == []
            pyplot().close(fig)


def test_animation_mp4_where_ffmpeg_exists(tmp_path: Path) -> None:
    from matplotlib import animation

    from mavswarm.plots.maps import animate

    if not animation.writers.is_available("ffmpeg"):
        pytest.skip("ffmpeg not installed: the GIF is written, no MP4")
    with paper_style():
        paths = animate(_scene(), tmp_path, max_frames=5)
    assert [p.suffix for p in paths] == [".gif", ".mp4"]
    assert (tmp_path / "animation.mp4").stat().st_size > 1000
