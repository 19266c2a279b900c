"""summary.json of a live run: mission, seeds, versions, result, totals, per-vehicle story."""

from __future__ import annotations

import bisect
from collections import Counter
from typing import TYPE_CHECKING

from mavswarm.twin.link import RX, TX, Traffic
from mavswarm.twin.results import versions

if TYPE_CHECKING:
    from mavswarm.twin.server import _Context


def _round_at(starts: list[float], t: float) -> int:
    """The round that was running at vehicle-clock time t (0 = before round 1)."""
    return max(0, bisect.bisect_right(starts, t) - 1)


def vehicle_story(ctx: _Context) -> list[dict]:
    """Per vehicle: link, final phase, failure, events (with round), command results, traffic."""
    twins = ctx.twins
    if twins is None:
        return []
    starts = ctx.loop.round_starts if ctx.loop is not None else []
    out = []
    for s in twins.sessions:
        ch = twins.io.channels[s.index] if twins.io is not None else None
        results = Counter(f"{r.label}: {r.result}" for r in s.commands.log)
        rejected = [{"t_s": r.time_s - ctx.t0, "command": r.command, "label": r.label,
                     "result": r.result, "attempts": r.attempts}
                    for r in s.commands.log if r.result != "ACCEPTED"]
        traffic = ch.traffic if ch is not None else Traffic()
        out.append({
            "index": s.index, "sysid": s.sysid, "url": ctx.urls[s.index] if ctx.urls else None,
            "phase": s.phase.value, "lost": s.lost, "failure": s.failure or None,
            "events": [{"t_s": t - ctx.t0, "round": _round_at(starts, t), "event": e}
                       for t, e in s.events],
            "commands": dict(sorted(results.items())), "commands_not_accepted": rejected,
            "command_resends": s.commands.resends, "setpoint_restreams": s.restreams,
            "rx": dict(zip(("msgs", "bytes"), traffic.total(RX), strict=True)),
            "tx": dict(zip(("msgs", "bytes"), traffic.total(TX), strict=True)),
            "drops": dict(traffic.drops),
        })
    return out


def traffic_totals(ctx: _Context) -> dict:
    """Whole-run traffic: per direction and message type, drops, decision vs background."""
    total = Traffic()
    twins = ctx.twins
    if twins is not None and twins.io is not None:
        for ch in twins.io.channels:
            total.merge(ch.traffic)
        shared = [t for t in twins.io.link_traffic
                  if all(t is not ch.traffic for ch in twins.io.channels)]
        for t in shared:
            for k, v in t.drops.items():
                total.drop(k, v)
    rows = ctx.folder.rows
    decision_rx = sum(r["decision_rx"] for r in rows if r["round"] > 0)
    decision_tx = sum(r["decision_tx"] for r in rows if r["round"] > 0)
    decision = sum(r["decision_msgs"] for r in rows if r["round"] > 0)
    decision_bytes = sum(r["decision_bytes"] for r in rows if r["round"] > 0)
    n_rx, b_rx = total.total(RX)
    n_tx, b_tx = total.total(TX)
    return {
        "by_type": total.as_dict(),
        "rx_msgs": n_rx, "rx_bytes": b_rx, "tx_msgs": n_tx, "tx_bytes": b_tx,
        "decision_msgs": decision, "decision_bytes": decision_bytes,
        "background_msgs": n_rx + n_tx - decision,
        "background": _background(total, decision_rx, decision_tx),
        "model_tx": ctx.result.model_tx if ctx.loop is None else ctx.loop.result.model_tx,
        "dropped": sum(total.drops.values()),
        "gcs_forwarded_frames": twins.io.gcs_frames if twins and twins.io else 0,
        "tlog_frames": ctx.tlog.frames,
    }


def _background(total: Traffic, decision_rx: int, decision_tx: int) -> dict[str, int]:
    """Background messages by kind (everything that is not a decision report or setpoint)."""
    def n(direction: str, mtype: str) -> int:
        return total.msgs.get((direction, mtype), [0, 0])[0]

    heartbeats = n(RX, "HEARTBEAT") + n(TX, "HEARTBEAT")
    commands = n(TX, "COMMAND_LONG") + n(RX, "COMMAND_ACK")
    setpoints = n(TX, "SET_POSITION_TARGET_GLOBAL_INT") - decision_tx
    telemetry = (total.total(RX)[0] - n(RX, "HEARTBEAT") - n(RX, "COMMAND_ACK") - decision_rx)
    return {"heartbeats": heartbeats, "command_handshakes": commands,
            "setpoint_restreams_and_startup": setpoints, "telemetry_streams": telemetry}


def build_summary(ctx: _Context) -> dict:
    """The whole summary.json; `complete` is True only after a clean end (exit code 0)."""
    m = ctx.mission
    res = ctx.loop.result if ctx.loop is not None else ctx.result
    lost = [{"vehicle": v["index"], "round": e["round"], "t_s": e["t_s"]}
            for v in vehicle_story(ctx) for e in v["events"] if e["event"] == "lost"]
    return {
        "kind": "live", "complete": ctx.exit_code == 0, "exit_code": ctx.exit_code,
        "message": ctx.message, "mission": m,
        "seeds": {"mission_seed": m.seed, "decision_streams": f"BatchRng({m.seed}, runs=1)",
                  "emulator_seed": m.seed if ctx.mode == "emulate" else None},
        "versions": versions(), "vehicles_mode": ctx.mode,
        "sensor_source": m.sensor.source,
        "result": {"rounds": res.rounds, "stop_reason": res.stop_reason, "final": res.final,
                   "rounds_to_fraction": res.reached_round, "fraction": m.metrics.fraction,
                   "arrival_radius_m": m.metrics.arrival_radius_m},
        "lost": lost,
        "traffic": traffic_totals(ctx),
        "vehicles": vehicle_story(ctx),
        "files": ["summary.json", "rounds.csv", "trajectories.csv", "mission.tlog",
                  "figures drawn by `mavswarm run` / `mavswarm plot`: convergence, scenario_map,"
                  " trajectory_map (.png/.pdf), animation.gif (.mp4 with ffmpeg)"],
    }
