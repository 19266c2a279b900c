"""Dask worker preload for the embedded LocalCluster: leave the terminal's process group.

A Ctrl-C reaches every process of the foreground group; the sweep's own process handles it
(stops scheduling, keeps finished units, closes the cluster), so its workers must not die
of it first and lose the units in flight.
"""

from __future__ import annotations

import contextlib
import os


def dask_setup(worker: object) -> None:
    """Called by Dask in each worker process at start."""
    with contextlib.suppress(OSError):
        os.setpgid(0, 0)
