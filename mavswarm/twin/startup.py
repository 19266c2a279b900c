"""Why a swarm's start-up fell short: the vehicles grouped by what each of them failed on."""

from __future__ import annotations

from collections import defaultdict

from mavswarm.twin.vehicle_session import VehicleSession


def _indices(ids: list[int], urls: list[str] | None, limit: int = 20) -> str:
    shown = ", ".join(f"{i} ({urls[i]})" if urls else str(i) for i in ids[:limit])
    return shown + (f", ... ({len(ids) - limit} more)" if len(ids) > limit else "")


def startup_failures(sessions: list[VehicleSession], have: int, need: int, what: str,
                     urls: list[str]) -> str:
    """'only 3/5 vehicle(s) ready (flight.min_live_fraction needs 5); 1 never answered within
    20 s: 3 (udpin:...); 1 arm: DENIED: 4' -- every vehicle not ready, under why it failed."""
    why: dict[str, list[int]] = defaultdict(list)
    for s in sessions:
        if s.ready:
            continue
        reason = s.failure or ("lost" if s.lost else s.phase.value)
        why[reason].append(s.index)
    groups = sorted(why.items(), key=lambda kv: (-len(kv[1]), kv[0]))
    listing = "; ".join(
        f"{len(ids)} {reason}: {_indices(ids, urls if reason.startswith('never') else None)}"
        for reason, ids in groups)
    return (f"only {have}/{len(sessions)} vehicle(s) {what} (flight.min_live_fraction needs "
            f"{need}); {listing}")
