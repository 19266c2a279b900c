"""Offline outputs: a run folder written atomically (temp folder, then rename), CSV, JSON, PNG."""

from __future__ import annotations

import contextlib
import csv
import json
import os
import shutil
import tempfile
import time
import types
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

import numpy as np

from mavswarm import __version__


def default_out(kind: str) -> Path:
    """A new folder name under runs/ for `kind`."""
    return Path("runs") / f"{kind}-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}"


def check_out(out: Path) -> None:
    """Refuse an output folder that already has content (nothing is overwritten)."""
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise FileExistsError(f"--out {out}: exists and is not an empty folder")


@contextlib.contextmanager
def atomic_dir(out: Path) -> Iterator[Path]:
    """Yield a temp folder beside `out`; it becomes `out` only if the block succeeds."""
    check_out(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        yield tmp
        if out.exists():
            out.rmdir()
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def write_csv(path: Path, header: Sequence[str], rows: Iterable[Sequence[object]]) -> None:
    """Write a CSV with a header row."""
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)


def write_json(path: Path, data: dict) -> None:
    """Write JSON with the package version added."""
    data = {"mavswarm_version": __version__, **data}
    path.write_text(json.dumps(data, indent=2, default=_jsonable) + "\n")


def _jsonable(obj: object) -> object:
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def median_or_never(values: np.ndarray) -> float | None:
    """Median over all runs, a run that never reached the target (-1) counting as infinite;
    None ("never") when at least half the runs never did."""
    med = np.median(np.where(values >= 0, values, np.inf).astype(float))
    return float(med) if np.isfinite(med) else None


def pyplot() -> types.ModuleType:
    """matplotlib's pyplot on the non-interactive Agg backend (see mavswarm.plots.style)."""
    from mavswarm.plots.style import pyplot as agg_pyplot

    return agg_pyplot()


def target_tag(fraction: float) -> str:
    """The target fraction as a column-name suffix: 0.9 -> '90pct', 0.925 -> '92_5pct'."""
    return f"{round(fraction * 100, 6):g}".replace(".", "_") + "pct"
