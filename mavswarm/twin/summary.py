"""summary.json of a live run: mission, seeds, versions, result, totals, per-vehicle story
(end state included), and the one closing line printed on stdout."""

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
        radio = twins.io.radio.by_vehicle.get(s.index) if twins.io and twins.io.radio else None
        out.append({
            "index": s.index, "sysid": s.sysid, "url": ctx.urls[s.index] if ctx.urls else None,
            "phase": s.phase.value, "end_state": ctx.end_states.get(s.index, s.end_state()),
            "lost": s.lost, "failure": s.failure or None,
            "events": [{"t_s": t - ctx.t0, "round": _round_at(starts, t), "event": e}
                       for t, e in s.events],
            "commands": dict(sorted(results.items())), "commands_not_accepted": rejected,
            "command_resends": s.commands.resends, "setpoint_restreams": s.restreams,
            "rx": dict(zip(("msgs", "bytes"), traffic.total(RX), strict=True)),
            "tx": dict(zip(("msgs", "bytes"), traffic.total(TX), strict=True)),
            "drops": dict(traffic.drops),
            "radio": radio.tally.fields() if radio is not None else None,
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
    rows = ctx.folder.rows if ctx.folder is not None else []
    decision_rx = sum(r["decision_rx"] for r in rows if r["round"] > 0)
    decision_tx = sum(r["decision_tx"] for r in rows if r["round"] > 0)
    decision = sum(r["decision_msgs"] for r in rows if r["round"] > 0)
    decision_bytes = sum(r["decision_bytes"] for r in rows if r["round"] > 0)
    n_rx, b_rx = total.total(RX)
    n_tx, b_tx = total.total(TX)
    radio = twins.io.radio if twins is not None and twins.io is not None else None
    background = n_rx + n_tx - decision
    if radio is not None:  # measured on the wire: what the vehicles sent, lost frames too
        f = radio.total.fields()
        background = f["up_background_sent"] + f["down_background_sent"]
    return {
        "by_type": total.as_dict(),
        "rx_msgs": n_rx, "rx_bytes": b_rx, "tx_msgs": n_tx, "tx_bytes": b_tx,
        "decision_msgs": decision, "decision_bytes": decision_bytes,
        "background_msgs": background,
        "background": _background(total, decision_rx if radio is None else sum(
            r["up_decision_delivered"] for r in rows if r["round"] > 0), decision_tx),
        "model_tx": ctx.result.model_tx if ctx.loop is None else ctx.loop.result.model_tx,
        "dropped": sum(total.drops.values()),
        "gcs_forwarded_frames": twins.io.gcs_frames if twins and twins.io else 0,
        "gcs_to_vehicle_frames": twins.io.gcs_to_vehicles if twins and twins.io else 0,
        "tlog_frames": ctx.tlog.frames if ctx.tlog is not None else 0,
        "radio": _radio(radio, rows),
    }


def _radio(radio, rows: list[dict]) -> dict | None:
    """The radio's impairment and frame totals, plus the mean per round (rounds >= 1)."""
    if radio is None:
        return None
    out = radio.summary()
    flown = [r for r in rows if r["round"] > 0]
    out["per_round_mean"] = {k: sum(r[k] for r in flown) / len(flown)
                             for k in out["frames"]} if flown else {}
    return out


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


def _result(ctx: _Context):
    return ctx.loop.result if ctx.loop is not None else ctx.result


def stop_reason(ctx: _Context) -> str:
    """Why the mission ended: the round loop's reason, or what cut it short."""
    res = _result(ctx)
    return ctx.stop_reason or res.stop_reason or ("interrupted" if res.rounds else "not started")


def lost_counts(ctx: _Context) -> tuple[int, int]:
    """(vehicles lost at any time, vehicles lost at the end)."""
    if ctx.twins is None:
        return 0, 0
    ss = ctx.twins.sessions
    ever = sum(1 for s in ss if any(e == "lost" for _, e in s.events))
    return ever, sum(1 for s in ss if s.lost)


def end_state_counts(ctx: _Context) -> dict[str, int]:
    """How many vehicles ended in each end state."""
    if ctx.twins is None:
        return {}
    return dict(Counter(ctx.end_states.get(s.index, s.end_state()) for s in ctx.twins.sessions))


def build_summary(ctx: _Context) -> dict:
    """The whole summary.json; `complete` is True only after a clean end (exit code 0)."""
    m = ctx.mission
    res = _result(ctx)
    story = vehicle_story(ctx)
    lost = [{"vehicle": v["index"], "round": e["round"], "t_s": e["t_s"]}
            for v in story for e in v["events"] if e["event"] == "lost"]
    ever, at_end = lost_counts(ctx)
    files = [f for f in ("summary.json", "rounds.csv", "trajectories.csv", "mission.tlog",
                         "convergence.png")
             if ctx.folder is not None and (f == "summary.json" or (ctx.folder.dir / f).exists())]
    return {
        "kind": "live", "complete": ctx.exit_code == 0, "exit_code": ctx.exit_code,
        "message": ctx.message, "mission": m,
        "seeds": {"mission_seed": m.seed, "decision_streams": f"BatchRng({m.seed}, runs=1)",
                  "emulator_seed": m.seed if ctx.mode == "emulate" else None},
        "versions": versions(), "vehicles_mode": ctx.mode,
        "sensor_source": m.sensor.source,
        "result": {"rounds": res.rounds, "stop_reason": stop_reason(ctx), "final": res.final,
                   "rounds_to_fraction": res.reached_round, "fraction": m.metrics.fraction,
                   "arrival_radius_m": m.metrics.arrival_radius_m},
        "end_states": end_state_counts(ctx),
        "not_down": [v["index"] for v in story if v["end_state"] in ("airborne", "unreachable")],
        "lost": lost, "lost_ever": ever, "lost_at_end": at_end,
        "traffic": traffic_totals(ctx),
        "vehicles": story,
        "files": files,
    }


def closing_line(ctx: _Context, out_dir) -> str:
    """One line on stdout, like `mavswarm simulate` prints: result, live, lost, end states."""
    res = _result(ctx)
    final = res.final or {}
    n = ctx.mission.agents.count
    ever, at_end = lost_counts(ctx)
    states = end_state_counts(ctx)
    down = ", ".join(f"{k} {v}" for k, v in sorted(states.items()))
    return (f"wrote {out_dir}: {res.rounds} rounds ({stop_reason(ctx)}), "
            f"{final.get('within', 0.0):.0%} within {ctx.mission.metrics.arrival_radius_m:g} m "
            f"({final.get('live', 0)}/{n} live), mean {final.get('mean_m', float('nan')):.2f} m, "
            f"{res.model_tx} model tx, {ever} vehicle(s) lost ({at_end} at the end), "
            f"end states: {down or 'none'}, exit {ctx.exit_code}")
