"""summary.json of a live run: mission, seeds, versions, result, totals, per-vehicle story
(end state included), and the one closing line printed on stdout; all read from a frozen
`RunReport` that the server takes of its run (`vehicle_story` and `traffic_totals` build
its parts from the fleet's sessions and links)."""

from __future__ import annotations

import bisect
from collections import Counter
from dataclasses import dataclass
from types import MappingProxyType

from mavswarm.mission import Mission
from mavswarm.twin.link import RX, TX, Traffic
from mavswarm.twin.results import versions
from mavswarm.twin.rounds import RoundsResult


@dataclass(frozen=True)
class RunReport:
    """What a live run did, taken once (at the start and at the end) for summary.json and the
    closing line: plain data, no links to the live objects."""

    mission: Mission
    mode: str  # emulate | connect
    exit_code: int | None
    message: str
    stop_reason: str  # what cut the mission short ("" = the round loop's own reason)
    rounds: int
    loop_stop_reason: str
    model_tx: int
    final: MappingProxyType
    reached_round: int | None
    vehicles: tuple[dict, ...]  # vehicle_story
    traffic: MappingProxyType  # traffic_totals
    files: tuple[str, ...]
    session_errors: int = 0  # session polls that raised (counted; the others kept going)
    session_error: str = ""  # the last of them: "vehicle i: Type: message"

    @property
    def stop(self) -> str:
        """Why the mission ended: the round loop's reason, or what cut it short."""
        return self.stop_reason or self.loop_stop_reason or (
            "interrupted" if self.rounds else "not started")

    def lost_counts(self) -> tuple[int, int]:
        """(vehicles lost at any time, vehicles lost at the end)."""
        ever = sum(1 for v in self.vehicles if any(e["event"] == "lost" for e in v["events"]))
        return ever, sum(1 for v in self.vehicles if v["lost"])

    def end_state_counts(self) -> dict[str, int]:
        """How many vehicles ended in each end state."""
        return dict(Counter(v["end_state"] for v in self.vehicles))


def freeze_result(res: RoundsResult) -> dict:
    """The RunReport fields of a round loop's result."""
    return {"rounds": res.rounds, "loop_stop_reason": res.stop_reason,
            "model_tx": res.model_tx, "final": MappingProxyType(dict(res.final)),
            "reached_round": res.reached_round}


def _round_at(starts: list[float], t: float) -> int:
    """The round that was running at vehicle-clock time t (0 = before round 1)."""
    return max(0, bisect.bisect_right(starts, t) - 1)


def vehicle_story(sessions, channels, urls: list[str], starts: list[float], t0: float,
                  end_states: dict[int, str]) -> list[dict]:
    """Per vehicle: link, final phase, failure, events (with round), command results, traffic."""
    out = []
    for s in sessions:
        ch = channels[s.index] if channels is not None else None
        results = Counter(f"{r.label}: {r.result}" for r in s.commands.log)
        rejected = [{"t_s": r.time_s - t0, "command": r.command, "label": r.label,
                     "result": r.result, "attempts": r.attempts}
                    for r in s.commands.log if r.result != "ACCEPTED"]
        traffic = ch.traffic if ch is not None else Traffic()
        radio = ch.transport.radio if ch is not None and ch.transport is not None \
            and not ch.shared_link else None  # a shared link's radio is the whole link's
        out.append({
            "index": s.index, "sysid": s.sysid, "url": urls[s.index] if urls else None,
            "autopilot": s.ap.name if s.ever_heard else None,
            "phase": s.phase.value, "end_state": end_states.get(s.index, s.end_state()),
            "lost": s.lost, "failure": s.failure or None,
            "events": [{"t_s": t - t0, "round": _round_at(starts, t), "event": e}
                       for t, e in s.events],
            "commands": dict(sorted(results.items())), "commands_not_accepted": rejected,
            "command_resends": s.commands.resends, "setpoint_restreams": s.restreams,
            "rx": dict(zip(("msgs", "bytes"), traffic.total(RX), strict=True)),
            "tx": dict(zip(("msgs", "bytes"), traffic.total(TX), strict=True)),
            "drops": dict(traffic.drops),
            "radio": radio.tally.fields() if radio is not None else None,
        })
    return out


def traffic_totals(io, rows: list[dict], model_tx: int, tlog_frames: int) -> dict:
    """Whole-run traffic: per direction and message type, drops, decision vs background."""
    total = Traffic()
    if io is not None:
        for ch in io.channels:
            total.merge(ch.traffic)
        shared = [t for t in io.link_traffic if all(t is not ch.traffic for ch in io.channels)]
        for t in shared:
            for k, v in t.drops.items():
                total.drop(k, v)
    decision_rx = sum(r["decision_rx"] for r in rows if r["round"] > 0)
    decision_tx = sum(r["decision_tx"] for r in rows if r["round"] > 0)
    decision = sum(r["decision_msgs"] for r in rows if r["round"] > 0)
    decision_bytes = sum(r["decision_bytes"] for r in rows if r["round"] > 0)
    n_rx, b_rx = total.total(RX)
    n_tx, b_tx = total.total(TX)
    radio = io.radio if io is not None else None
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
        "model_tx": model_tx,
        "dropped": sum(total.drops.values()),
        "gcs_forwarded_frames": io.gcs_frames if io is not None else 0,
        "gcs_to_vehicle_frames": io.gcs_to_vehicles if io is not None else 0,
        "tlog_frames": tlog_frames,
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


def build_summary(r: RunReport) -> dict:
    """The whole summary.json; `complete` is True only after a clean end (exit code 0)."""
    m = r.mission
    lost = [{"vehicle": v["index"], "round": e["round"], "t_s": e["t_s"]}
            for v in r.vehicles for e in v["events"] if e["event"] == "lost"]
    ever, at_end = r.lost_counts()
    return {
        "kind": "live", "complete": r.exit_code == 0, "exit_code": r.exit_code,
        "message": r.message, "mission": m,
        "seeds": {"mission_seed": m.seed, "decision_streams": f"BatchRng({m.seed}, runs=1)",
                  "emulator_seed": m.seed if r.mode == "emulate" else None},
        "versions": versions(), "vehicles_mode": r.mode,
        "sensor_source": m.sensor.source,
        "result": {"rounds": r.rounds, "stop_reason": r.stop, "final": dict(r.final),
                   "rounds_to_fraction": r.reached_round, "fraction": m.metrics.fraction,
                   "arrival_radius_m": m.metrics.arrival_radius_m},
        "end_states": r.end_state_counts(),
        "not_down": [v["index"] for v in r.vehicles
                     if v["end_state"] in ("airborne", "unreachable")],
        "lost": lost, "lost_ever": ever, "lost_at_end": at_end,
        "traffic": dict(r.traffic),
        "session_errors": {"count": r.session_errors, "last": r.session_error or None},
        "vehicles": list(r.vehicles),
        "files": list(r.files),
    }


def closing_line(r: RunReport, out_dir) -> str:
    """One line on stdout, like `mavswarm simulate` prints: result, live, lost, end states."""
    final = r.final or {}
    n = r.mission.agents.count
    ever, at_end = r.lost_counts()
    down = ", ".join(f"{k} {v}" for k, v in sorted(r.end_state_counts().items()))
    return (f"wrote {out_dir}: {r.rounds} rounds ({r.stop}), "
            f"{final.get('within', 0.0):.0%} within {r.mission.metrics.arrival_radius_m:g} m "
            f"({final.get('live', 0)}/{n} live), mean {final.get('mean_m', float('nan')):.2f} m, "
            f"{r.model_tx} model tx, {ever} vehicle(s) lost ({at_end} at the end), "
            f"end states: {down or 'none'}, exit {r.exit_code}")
