"""Sweeps: grids of missions x Monte-Carlo runs on dask.distributed, resumable, with CIs.

Imports are lazy so that a Dask worker unpickling `mavswarm.sweeps.units.compute_unit` loads
only the engine, not the client side (scipy, tqdm, plots).
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "sweep": "engine", "SweepInterrupted": "engine", "SweepResult": "engine",
    "Cell": "spec", "Sweep": "spec", "SweepError": "spec", "load_sweep": "spec",
    "parse_sweep": "spec",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"mavswarm.sweeps.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'mavswarm.sweeps' has no attribute {name!r}")
