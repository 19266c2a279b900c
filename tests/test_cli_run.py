"""`mavswarm run` from the command line: start-up and landing phases reported as they happen,
plain round lines off a terminal, the closing line, and the run's maps and animation."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.timeout(300)

MISSION = """name: tiny
seed: 3
rounds: 12
agents: {count: 3}
vehicles: {emulate: {speed_factor: 20.0}}
"""


def test_run_reports_phases_rounds_and_draws_its_figures(tmp_path: Path) -> None:
    path = tmp_path / "m.yaml"
    path.write_text(MISSION)
    out = tmp_path / "run"
    env = {**os.environ, "MAVSWARM_CHECK_FIGURES": "1"}  # figure rule breaks warn on stderr
    r = subprocess.run([sys.executable, "-m", "mavswarm", "run", str(path), "--out", str(out)],
                       capture_output=True, text=True, timeout=280, cwd=ROOT, env=env)
    assert r.returncode == 0, r.stderr
    err = r.stderr
    assert "FigureLayoutWarning" not in err
    assert "\r" not in err
    lines = err.splitlines()
    startup = [ln for ln in lines if ln.startswith("start-up:")]
    landing = [ln for ln in lines if ln.startswith("landing:")]
    rounds = [ln for ln in lines if ln.startswith("run: ")]
    # start-up counts only grow, end with every vehicle in OFFBOARD, and come before round 1
    assert startup[-1] == "start-up: connected 3/3, armed 3/3, took off 3/3, offboard 3/3"
    counts = [[int(x) for x in re.findall(r"(\d+)/3", ln)] for ln in startup]
    pairs = zip(counts, counts[1:], strict=False)
    assert all(a <= b for prev, cur in pairs for a, b in zip(prev, cur, strict=True))
    assert lines.index(startup[-1]) < lines.index(rounds[0])
    # one line every round here (5% of 12 rounds rounds up to 1), then landing, all landed
    assert [ln.split()[1] for ln in rounds] == [f"{t}/12" for t in range(1, 13)]
    assert lines.index(rounds[-1]) < lines.index(landing[0])
    assert landing[-1] == "landing: landing 0/3, landed 3/3"
    assert r.stdout.startswith(f"wrote {out}: 12 rounds")
    for stem in ("convergence", "scenario_map", "trajectory_map"):
        assert (out / f"{stem}.pdf").exists()
        with Image.open(out / f"{stem}.png") as im:
            assert im.info["dpi"][0] >= 200
    with Image.open(out / "animation.gif") as gif:
        assert gif.n_frames == 13  # rounds 0..12
