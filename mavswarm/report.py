"""Output folders and offline outputs: CSV, JSON, PNG.

An output folder is owned by one process: `claim_out` follows symlinks, creates the folder
(empty) and holds an exclusive `flock` on it for the whole run, so a second writer is
refused (`OutputError`, exit 2); the kernel drops the lock when the owner dies, even by
SIGKILL. `atomic_dir` builds the results in a hidden `.NAME.mavswarm-partial` folder beside
the output and renames it over the empty folder only when the block succeeds; a partial
folder left by a killed run is removed by the next run in the same parent folder.
"""

from __future__ import annotations

import contextlib
import csv
import fcntl
import json
import math
import os
import shutil
import time
import types
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

import numpy as np

from mavswarm import __version__

PARTIAL = ".mavswarm-partial"
STALE_AFTER_S = 10.0


class OutputError(ValueError):
    """An output folder that cannot be used (exists with content, in use, not creatable)."""


def default_out(kind: str) -> Path:
    """A new folder name under runs/ for `kind`."""
    return Path("runs") / f"{kind}-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}"


def resolve_out(out: Path) -> Path:
    """`out` with every symlink followed; a dangling symlink is refused."""
    out = Path(out)
    if out.is_symlink() and not out.exists():
        raise OutputError(f"--out {out}: a dangling symlink (to {os.readlink(out)})")
    try:
        return out.resolve()
    except (OSError, RuntimeError) as exc:  # a symlink loop
        raise OutputError(f"--out {out}: cannot resolve ({exc})") from None


def check_out(out: Path) -> None:
    """Refuse an output folder that already has content (nothing is overwritten)."""
    real = resolve_out(out)
    try:
        taken = real.exists() and (not real.is_dir() or any(real.iterdir()))
    except OSError as exc:
        raise OutputError(f"--out {out}: cannot be used ({exc.strerror})") from None
    if taken:
        raise OutputError(f"--out {out}: exists and is not an empty folder")


@contextlib.contextmanager
def claim_out(out: Path) -> Iterator[Path]:
    """Own output folder `out` (created empty if needed) for the block; yields its real path.

    OutputError if it has content, cannot be created, or another process owns it. If the
    block fails and the folder is still empty, a folder this call created is removed again.
    """
    real = resolve_out(out)
    check_out(real)
    created = not real.exists()
    try:
        real.mkdir(parents=True, exist_ok=True)
        fd = os.open(real, os.O_RDONLY | os.O_DIRECTORY | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise OutputError(f"--out {out}: cannot create the folder ({exc.strerror})") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise OutputError(f"--out {out}: in use by another mavswarm process") from None
        check_out(real)  # filled by someone else between our check and our lock
        try:
            yield real
        except BaseException:
            if created:
                with contextlib.suppress(OSError):
                    real.rmdir()  # only if still empty
            raise
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_dir(out: Path) -> Iterator[Path]:
    """Yield a hidden folder beside `out`; it becomes `out` only if the block succeeds."""
    with claim_out(out) as real:
        sweep_partials(real.parent)
        tmp = real.parent / f".{real.name}{PARTIAL}"
        shutil.rmtree(tmp, ignore_errors=True)  # ours (we own `out`): left by a killed run
        try:
            tmp.mkdir()
        except OSError as exc:
            raise OutputError(f"--out {out}: cannot write beside it ({exc.strerror})") from None
        try:
            yield tmp
            os.replace(tmp, real)  # an empty folder is replaced atomically
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise


def sweep_partials(parent: Path) -> list[Path]:
    """Remove partial folders in `parent` that a killed run left (their output folder is not
    owned by any process and they are older than STALE_AFTER_S); returns what was removed."""
    removed = []
    try:
        entries = [p for p in parent.iterdir() if p.name.startswith(".")
                   and p.name.endswith(PARTIAL) and p.is_dir() and not p.is_symlink()]
    except OSError:
        return removed
    for p in entries:
        owner = parent / p.name[1:-len(PARTIAL)]
        try:
            if time.time() - p.stat().st_mtime < STALE_AFTER_S or _owned(owner):
                continue
        except OSError:
            continue
        shutil.rmtree(p, ignore_errors=True)
        removed.append(p)
    return removed


def _owned(folder: Path) -> bool:
    """True if some process holds the lock of `folder`."""
    try:
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        return False
    except BlockingIOError:
        return True
    finally:
        os.close(fd)


def write_csv(path: Path, header: Sequence[str], rows: Iterable[Sequence[object]]) -> None:
    """Write a CSV with a header row."""
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)


def write_json(path: Path, data: dict) -> None:
    """Write strict JSON (NaN and infinities become null) with the package version added."""
    data = {"mavswarm_version": __version__, **data}
    path.write_text(json.dumps(finite_json(data), indent=2, allow_nan=False) + "\n")


def finite_json(obj: object) -> object:
    """`obj` as plain JSON data: numpy scalars and arrays unwrapped, paths as text, every
    non-finite float as None (bare NaN is not JSON)."""
    if isinstance(obj, dict):
        return {str(k): finite_json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return finite_json(obj.tolist())
    if isinstance(obj, np.generic):
        return finite_json(obj.item())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Path):
        return str(obj)
    if obj is None or isinstance(obj, str | int | bool):
        return obj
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
