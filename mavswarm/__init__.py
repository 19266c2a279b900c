"""mavswarm: PSO swarm search over MAVLink, with a PX4-like emulator and a Monte-Carlo engine.

Notebook API (imported lazily): `load_mission(path)`, `simulate(mission, runs, seed)` and
`sweep(spec, out, client=...)`; see docs/api.md.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_EXPORTS = {
    "load_mission": "mavswarm.mission", "parse_mission": "mavswarm.mission",
    "Mission": "mavswarm.mission", "MissionError": "mavswarm.mission",
    "simulate": "mavswarm.montecarlo", "SimResult": "mavswarm.montecarlo",
    "sweep": "mavswarm.sweeps.engine", "SweepResult": "mavswarm.sweeps.engine",
    "SweepInterrupted": "mavswarm.sweeps.engine",
    "load_sweep": "mavswarm.sweeps.spec", "parse_sweep": "mavswarm.sweeps.spec",
    "SweepError": "mavswarm.sweeps.spec",
}
__all__ = ["__version__", *sorted(_EXPORTS)]


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'mavswarm' has no attribute {name!r}")
