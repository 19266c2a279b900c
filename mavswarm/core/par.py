"""When a compiled kernel runs its runs in parallel (numba prange) rather than in one thread.

A parallel launch costs a fork-join of the worker threads: negligible for large calls,
dominant for small ones (and much worse on a loaded machine), so kernels go parallel only
when a call has at least PARALLEL_MIN_WORK agent-runs (env MAVSWARM_PARALLEL_MIN_WORK).
"""

from __future__ import annotations

import os

import numba

PARALLEL_MIN_WORK = int(os.environ.get("MAVSWARM_PARALLEL_MIN_WORK", 100_000))


def use_parallel(runs: int, agents: int, weight: float = 1.0) -> bool:
    """True if a kernel over (runs, agents), `weight` x the cost of a PSO update, pays off."""
    return runs >= 2 and runs * agents * weight >= PARALLEL_MIN_WORK and \
        numba.get_num_threads() > 1
