"""What an offline simulation needs in memory, and what this machine has: checked before
anything is allocated, so a mission too big for the machine is refused with both numbers.

The estimate is an upper bound fitted to tracemalloc peaks of `montecarlo.simulate` (numpy
reports its buffers to tracemalloc): ~330-1,950 bytes per (run, agent) across schemes and
sizes, 32-48 bytes per (round, run) for the curves, (R, N, K) picks for BS with small K and
(R, N, N) sort keys for BS with K above the Floyd range; see bench/README.md for the table.
"""

from __future__ import annotations

import os
from pathlib import Path

PER_RUN_AGENT = 2048
PER_ROUND_RUN = 48
FIXED = 64 << 20
BS_PICK_PER_K = 16
BS_SORT_PER_PAIR = 32
FLOYD_MAX_K = 24  # mavswarm.core.schemes._FLOYD_MAX_K


def sim_bytes(agents: int, runs: int, rounds: int, kind: str = "dt", k: int | None = 1) -> int:
    """Upper estimate of the peak bytes `simulate` needs for one batch of `runs` runs."""
    n = PER_RUN_AGENT * runs * agents + PER_ROUND_RUN * (rounds + 1) * runs + FIXED
    if kind == "bs" and agents > 1:
        kk = agents - 1 if k is None else min(k, agents - 1)
        if kk <= FLOYD_MAX_K:
            n += BS_PICK_PER_K * runs * agents * kk
        elif kk < agents - 1:
            n += BS_SORT_PER_PAIR * runs * agents * agents
    return n


def available_bytes() -> int:
    """Memory this process may still use: MemAvailable, capped by a cgroup v2 limit."""
    avail = _meminfo_available()
    limit = _cgroup_room()
    return min(v for v in (avail, limit) if v is not None) if (avail or limit) else 1 << 62


def _meminfo_available() -> int | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, AttributeError):
        return None


def _cgroup_room() -> int | None:
    base = Path("/sys/fs/cgroup")
    try:
        limit = (base / "memory.max").read_text().strip()
        if limit == "max":
            return None
        return int(limit) - int((base / "memory.current").read_text().strip())
    except (OSError, ValueError):
        return None


def human(n: float) -> str:
    """Bytes as a short human number (1.2 GiB)."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    return f"{n:.1f} PiB"


def too_big(agents: int, runs: int, rounds: int, kind: str = "dt",
            k: int | None = 1) -> str | None:
    """None if the simulation fits in memory, else a sentence with the estimate and what the
    machine has."""
    need = sim_bytes(agents, runs, rounds, kind, k)
    have = available_bytes()
    if need <= have:
        return None
    return (f"{agents} agents x {runs} runs x {rounds} rounds need about {human(need)}; "
            f"this machine has {human(have)} available")
