"""The run folder of a live mission: summary.json, rounds.csv, trajectories.csv, tlog.

Rows are appended and flushed as each round completes, so an interrupted run keeps every
completed round; `summary.json` is replaced atomically (write + rename) and says
`"complete": false` (plus an `INCOMPLETE` marker file) until the mission has ended cleanly.
"""

from __future__ import annotations

import csv
import json
import math
import os
import platform
from dataclasses import asdict, is_dataclass
from pathlib import Path

import numpy as np

from mavswarm.twin.radio import FIELDS as RADIO_FIELDS

ROUND_FIELDS = (
    "round", "wall_s", "vehicle_time_s", "live", "reports", "stale", "mean_m", "median_m",
    "within", "model_tx", "model_tx_cum", "decision_rx", "decision_tx", "decision_msgs",
    "decision_bytes", "rx_msgs", "rx_bytes", "tx_msgs", "tx_bytes", "background_msgs",
    "background_bytes", "dropped", "skipped", "timed_out",
    *RADIO_FIELDS,  # the radio's frames (blank when the links are a clean wire)
)
TRAJ_FIELDS = ("round", "vehicle", "sysid", "x_m", "y_m", "alt_m", "d_hat_m", "present",
               "target_x_m", "target_y_m")


def _jsonable(obj):
    if is_dataclass(obj):
        return _jsonable(asdict(obj))
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def write_json_atomic(path: Path, data: dict) -> None:
    """Write `data` as JSON to `path` through a temporary file and a rename."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(_jsonable(data), indent=2) + "\n")
    os.replace(tmp, path)


def versions() -> dict[str, str]:
    """Versions of the pieces that shape a run's result."""
    import pymavlink

    import mavswarm

    return {"mavswarm": mavswarm.__version__, "python": platform.python_version(),
            "numpy": np.__version__, "pymavlink": getattr(pymavlink, "__version__", "?")}


class RunFolder:
    """Owns the output files of one live run."""

    def __init__(self, out_dir: Path) -> None:
        self.dir = Path(out_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.marker = self.dir / "INCOMPLETE"
        self.marker.write_text("this run has not finished (or was interrupted)\n")
        self._rounds_fh = open(self.dir / "rounds.csv", "w", newline="")  # noqa: SIM115
        self._traj_fh = open(self.dir / "trajectories.csv", "w", newline="")  # noqa: SIM115
        self._rounds = csv.DictWriter(self._rounds_fh, ROUND_FIELDS)
        self._traj = csv.writer(self._traj_fh)
        self._rounds.writeheader()
        self._traj.writerow(TRAJ_FIELDS)
        self.rows: list[dict] = []

    @property
    def tlog_path(self) -> Path:
        """Where the MAVLink traffic log goes."""
        return self.dir / "mission.tlog"

    def add_round(self, row: dict, traj_rows: list[tuple]) -> None:
        """Append one completed round (and its per-vehicle rows) and flush both files."""
        self.rows.append(row)
        self._rounds.writerow({k: _fmt(row.get(k, "")) for k in ROUND_FIELDS})
        self._traj.writerows([[_fmt(v) for v in r] for r in traj_rows])
        self._rounds_fh.flush()
        self._traj_fh.flush()

    def write_summary(self, summary: dict) -> None:
        """Replace summary.json atomically; drop the INCOMPLETE marker when complete."""
        write_json_atomic(self.dir / "summary.json", summary)
        if summary.get("complete"):
            self.marker.unlink(missing_ok=True)

    def close(self) -> None:
        """Flush and close the CSV files (idempotent)."""
        for fh in (self._rounds_fh, self._traj_fh):
            if not fh.closed:
                fh.flush()
                fh.close()


def _fmt(v):
    if type(v) is float:  # the common case first (a round writes ~10 per vehicle)
        return f"{v:.4f}" if math.isfinite(v) else ""
    if isinstance(v, float | np.floating):
        return "" if not np.isfinite(v) else f"{float(v):.4f}"
    if isinstance(v, np.bool_ | bool):
        return int(v)
    return v
