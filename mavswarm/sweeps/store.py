"""A sweep's output folder: sweep.json (identity), units/ (finished units), a lock.

A folder is new (absent or empty), the same sweep (resume) or refused: a different sweep, or
anything that is not a sweep folder. Only one process writes a folder at a time.
"""

from __future__ import annotations

import fcntl
import json
import os
import platform
import sys
import tempfile
from pathlib import Path
from typing import IO, Any

import numpy as np

from mavswarm import __version__
from mavswarm.sweeps.spec import Sweep, SweepError, mission_dict
from mavswarm.sweeps.units import UnitFileError, read_unit

UNITS = "units"


class Folder:
    """An open (locked) sweep folder."""

    def __init__(self, out: Path, sweep: Sweep) -> None:
        self.out = out
        self.sweep = sweep
        self.fingerprint = sweep.fingerprint()
        self._lock: IO[str] | None = None

    def open(self) -> bool:
        """Create or reopen the folder; True when resuming. Raises SweepError if refused."""
        out = self.out
        if out.exists() and not out.is_dir():
            raise SweepError(f"--out {out}: exists and is not a folder")
        meta = out / "sweep.json"
        resuming = meta.exists()
        if resuming:
            try:
                old = json.loads(meta.read_text())
                old_fp = old["fingerprint"]
            except (OSError, ValueError, KeyError, TypeError):
                raise SweepError(f"--out {out}: sweep.json is unreadable, not a sweep "
                                 "folder") from None
            if old_fp != self.fingerprint:
                raise SweepError(f"--out {out}: holds a different sweep ({old.get('name')!r}, "
                                 f"fingerprint {old_fp}; this one is {self.fingerprint})")
        elif out.exists() and any(p.name != ".lock" for p in out.iterdir()):
            raise SweepError(f"--out {out}: exists, is not empty and holds no sweep")
        out.mkdir(parents=True, exist_ok=True)
        self._lock = (out / ".lock").open("w")
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self.close()
            raise SweepError(f"--out {out}: another sweep is writing this folder") from None
        if not resuming:
            self.write_meta({"status": "running"})
        return resuming

    def close(self) -> None:
        """Release the lock."""
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    @property
    def units_dir(self) -> Path:
        """Where finished units are stored."""
        return self.out / UNITS

    def load_units(self) -> list[dict[str, np.ndarray]]:
        """Every finished unit on disk; stray temp files from an interrupted write removed."""
        d = self.units_dir
        if not d.exists():
            return []
        for tmp in d.glob(".*.tmp"):
            tmp.unlink(missing_ok=True)
        rounds = {c.index: c.mission.rounds for c in self.sweep.cells}
        try:
            return [read_unit(p, self.fingerprint, rounds) for p in sorted(d.glob("*.npz"))]
        except UnitFileError as exc:
            raise SweepError(f"--out {self.out}: {exc}") from None

    def write_meta(self, extra: dict[str, Any]) -> None:
        """sweep.json: the sweep as parsed, every cell's full mission, seeds, versions."""
        sw = self.sweep
        data = {
            "mavswarm_version": __version__,
            "name": sw.name,
            "fingerprint": self.fingerprint,
            "runs": sw.runs,
            "seed": sw.seed,
            "swept_keys": list(sw.keys),
            "target": sw.target_label,
            "seeding": "run r of a cell uses SeedSequence(cell seed, spawn_key=(r, stream, "
                       "shape)); results depend only on (mission, seed, run index)",
            "sweep": sw.source,
            "cells": [{"cell": c.index, "label": c.label, "overrides": dict(c.overrides),
                       "values": sw.values(c), "seed": c.mission.seed,
                       "mission": mission_dict(c.mission)} for c in sw.cells],
            "versions": _versions(),
            **extra,
        }
        text = json.dumps(data, indent=2, default=str) + "\n"
        fd, tmp = tempfile.mkstemp(prefix=".sweep.json.", suffix=".tmp", dir=self.out)
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, self.out / "sweep.json")


def _versions() -> dict[str, str]:
    """Versions of what the results depend on (from package metadata: a sweep that runs
    inline does not import Dask)."""
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": sys.version.split()[0], "platform": platform.platform(),
           "numpy": np.__version__}
    for name in ("numba", "scipy", "dask", "distributed"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "absent"
    return out
