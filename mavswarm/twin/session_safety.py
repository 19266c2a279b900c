"""The safety half of a vehicle twin: landing until confirmed down, end states, a GCS
taking a vehicle over, confirming the stream plan. Mixed into `VehicleSession` (sans-I/O,
`now` passed in); split out so that each file stays one screenful of concerns.

Landing (every exit path of the server calls `start_landing` on every vehicle): a vehicle this
server ever armed or commanded to take off, or saw armed or in the air, gets HOLD + NAV_LAND;
`poll` then retries NAV_LAND while it is not on the ground, DISARM once it is, and asks for
EXTENDED_SYS_STATE when only the landed state is missing, until it is confirmed down: landed
(EXTENDED_SYS_STATE) and disarmed (HEARTBEAT), both reported after landing began. A lost
vehicle is retried when it comes back; nothing counts it as landed.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink2

from mavswarm.twin.commands import command_name
from mavswarm.twin.vehicle_state import (
    CMD_ARM,
    CMD_INTERVAL,
    CMD_LAND,
    CMD_REQUEST,
    ON_GROUND,
    Phase,
)

# what a GCS sends that flies the vehicle: mode, arm/disarm, take-off, land, RTL, reposition,
# mission start, loiter, termination; and the direct setpoint / mode / stick messages
GCS_TAKEOVER_COMMANDS = frozenset({176, 400, 22, 21, 20, 192, 300, 17, 185})
GCS_TAKEOVER_MESSAGES = frozenset({"SET_MODE", "SET_POSITION_TARGET_LOCAL_NED",
                                   "SET_POSITION_TARGET_GLOBAL_INT", "MANUAL_CONTROL"})
# a vehicle confirmed down stays down unless a HEARTBEAT says armed this long after: an older
# frame overtaken on a jittery link (`scheme.channel.jitter_ms`) is no new take-off
REARM_AFTER_DOWN_S = 1.0


class SafetyMixin:
    """Landing, end states, GCS take-over and stream confirmation of a `VehicleSession`."""

    def note_gcs(self, msg: mavlink2.MAVLink_message, now: float) -> None:
        """A GCS's frame to this vehicle: one that flies it (a mode, arming, landing, a
        setpoint) takes the vehicle out of the swarm (phase GCS, reported, not fought over);
        the server still lands it at the end of the mission."""
        mtype = msg.get_type()
        if mtype in ("COMMAND_LONG", "COMMAND_INT"):
            if msg.command not in GCS_TAKEOVER_COMMANDS:
                return
            what = command_name(msg.command)
        elif mtype in GCS_TAKEOVER_MESSAGES:
            what = mtype
        else:
            return
        if self.phase in (Phase.LANDING, Phase.DONE, Phase.FAILED, Phase.GCS):
            self.events.append((now, f"gcs: {what}"))
            return
        self.events.append((now, f"gcs: {what}: out of the swarm"))
        self.commands.clear()
        self._waiting = False
        self._enter(Phase.GCS, now)

    def start_landing(self, now: float) -> None:
        """Land (HOLD, NAV_LAND, then DISARM on the ground) if this vehicle ever flew; retried
        by `poll` until it is confirmed landed and disarmed (see `confirmed_down`)."""
        if self.phase is Phase.LANDING or (self.phase is Phase.DONE and self._land_s < math.inf):
            return
        self.commands.clear()
        self._waiting = False
        self._land_s = now
        if not self.must_land:
            self._enter(Phase.DONE, now)
            return
        self._enter(Phase.LANDING, now)
        self.events.append((now, "landing"))
        if not self.lost and self.ap.hold_before_land and self.tel.mode != self.ap.land:
            self._set_mode(self.ap.hold, "hold")
        self._push_land(now)

    @property
    def must_land(self) -> bool:
        """This vehicle was commanded to arm or take off, or was seen armed or in the air."""
        return self.flown or self.tel.armed or self.tel.landed_state not in (0, ON_GROUND)

    @property
    def confirmed_down(self) -> bool:
        """Landed and disarmed, both reported (EXTENDED_SYS_STATE, HEARTBEAT) since landing
        started; or never flown by this server."""
        if not self.must_land:
            return True
        return (self._ground_s >= self._land_s and self._hb_disarmed_s >= self._land_s
                and not self.tel.armed and self.tel.landed_state == ON_GROUND)

    def end_state(self) -> str:
        """landed | not_flown | never_connected | unreachable | airborne (not confirmed down)."""
        if not self.ever_heard:
            return "never_connected"
        if not self.must_land:
            return "not_flown"
        if self.confirmed_down or self._down_s is not None:
            return "landed"
        return "unreachable" if self.lost else "airborne"

    def note_armed_after_down(self, now: float) -> None:
        """A HEARTBEAT says armed: once past REARM_AFTER_DOWN_S after the vehicle was
        confirmed down, it is flying again (not down)."""
        if self._down_s is not None and now - self._down_s > REARM_AFTER_DOWN_S:
            self._down_s = None

    def _push_land(self, now: float) -> None:
        """NAV_LAND (PX4) or DO_SET_MODE LAND (ArduPilot), as the table says."""
        self._land_push_s = now
        if self.ap.land_by_mode:
            self._set_mode(self.ap.land, "land")
        else:
            self._cmd(CMD_LAND, (), label="land")

    def _step_landing(self, now: float) -> None:
        """Retry until confirmed down: NAV_LAND while not on the ground, DISARM once it is,
        a request for EXTENDED_SYS_STATE when only the landed state is missing."""
        if self.confirmed_down:
            self.events.append((now, "landed"))
            self._down_s = now
            self._enter(Phase.DONE, now)
            return
        if self.commands.busy or now - self._land_push_s < self.cfg.land_retry_s:
            return
        t = self.tel
        on_ground = t.landed_state == ON_GROUND and self._ground_s >= self._land_s
        self._land_push_s = now
        if on_ground and t.armed:
            self._cmd(CMD_ARM, (0,), label="disarm")
        elif not t.armed and self._hb_disarmed_s >= self._land_s:
            self._cmd(CMD_REQUEST, (mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,),
                      label="landed state")
        elif t.mode != self.ap.land or self.commands.log[-1:] and self.commands.log[-1].label \
                == "land" and self.commands.log[-1].result != "ACCEPTED":
            self._push_land(now)

    @property
    def off_streams(self) -> tuple[int, ...]:
        """Message ids this session turns off on its link (none where nothing flows unasked)."""
        if not self.ap.streams_by_default:
            return ()
        return tuple(mid for mid, hz in self.cfg.streams if hz <= 0)

    @property
    def on_streams(self) -> tuple[tuple[int, float], ...]:
        """(message id, Hz) this session asks for."""
        return tuple((mid, hz) for mid, hz in self.cfg.streams if hz > 0)

    @property
    def watched_streams(self) -> tuple[int, ...]:
        """Message ids whose counts `check_streams` needs: the streams turned off (PX4), or
        the streams asked for where nothing flows unasked (ArduPilot)."""
        if self.ap.streams_by_default:
            return self.off_streams
        return tuple(mid for mid, _ in self.on_streams)

    def check_streams(self, counts: dict[int, int], now: float) -> None:
        """Confirm the stream plan took effect: `counts` are the frames received so far of
        each watched stream. PX4: streams still arriving after their SET_MESSAGE_INTERVAL
        are asked again (up to 3 times); arming waits for this (PX4's firehose before the
        plan takes effect is what starves a loaded server of ACKs). ArduPilot: a stream
        asked for that does not arrive is asked again (a lost request, or another client's
        REQUEST_DATA_STREAM reset it)."""
        if self.streams_confirmed or self.commands.busy or not self.ever_heard:
            return
        if not self.ap.streams_by_default:
            self._check_on_streams(counts, now)
            return
        if self._stream_ref is None or now - self._stream_ref[0] < 1.0:
            if self._stream_ref is None:
                self._stream_ref = (now, counts)
            return
        t0, c0 = self._stream_ref
        rate_ok = max(1.0, 0.5 * (now - t0))
        still = [mid for mid, n in counts.items() if n - c0.get(mid, 0) > rate_ok]
        self._stream_ref = (now, counts)
        if not still:
            self.streams_confirmed = True
            self.events.append((now, "streams confirmed"))
        elif self._stream_resends >= 3:
            self.streams_confirmed = True
            self.events.append((now, f"streams still on after 3 re-sends: {still}"))
        else:
            self._stream_resends += 1
            self.events.append((now, f"streams re-sent: {still}"))
            for mid in still:
                self._cmd(CMD_INTERVAL, (mid, -1), label=f"interval {mid}")

    def _check_on_streams(self, counts: dict[int, int], now: float) -> None:
        rates = dict(self.on_streams)
        if self._stream_ref is None:
            self._stream_ref = (now, counts)
            return
        t0, c0 = self._stream_ref
        window = max(3.0, 2.5 / min(rates.values(), default=1.0))  # vehicle-time seconds
        if now - t0 < window:
            return
        missing = [mid for mid, n in counts.items() if n - c0.get(mid, 0) < 1]
        self._stream_ref = (now, counts)
        if not missing:
            self.streams_confirmed = True
            self.events.append((now, "streams confirmed"))
        elif self._stream_resends >= 5:
            self.streams_confirmed = True  # preflight still waits for position and health
            self.events.append((now, f"streams still missing after 5 re-sends: {missing}"))
        else:
            self._stream_resends += 1
            self.events.append((now, f"streams asked again: {missing}"))
            for mid in missing:
                self._cmd(CMD_INTERVAL, (mid, 1e6 / rates[mid]), label=f"interval {mid}")
