"""The runnable example of docs/api.md, run as a script (Dask's spawned workers re-import it)."""

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_api_example_runs(tmp_path):
    text = (ROOT / "docs" / "api.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) == 1
    script = tmp_path / "example.py"
    script.write_text(blocks[0])
    r = subprocess.run([sys.executable, str(script)], cwd=ROOT, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    lines = r.stdout.splitlines()
    assert lines[0].startswith("DT, 50 agents: mean distance after 60 rounds:")
    assert sum(line.startswith(("dt ", "bs ")) for line in lines) == 4
    for name in ("cells.csv", "runs.csv", "curves.csv", "curves.png", "by_agents_count.png",
                 "by_scheme_kind.png"):
        assert f"'{name}'" in lines[-1], lines[-1]
