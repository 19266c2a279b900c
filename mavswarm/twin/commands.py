"""MAVLink command handshake, sans-I/O: COMMAND_LONG out, COMMAND_ACK in, retries, results.

One command is in flight per vehicle at a time (as MAVSDK does). A missing COMMAND_ACK is
retried after the retry timeout, then 1.5 times longer each time (up to 4 x), up to `attempts`
sends, with `confirmation` counting the resends; IN_PROGRESS keeps waiting; any other result
ends the command and is recorded by name. The retry timeout adapts to the link as TCP's does
(RFC 6298): `retry_s` until an ACK is measured, then srtt + 4 rttvar (never below `retry_s`,
at most `MAX_RTO_S`), sampled only from commands answered after their first send (Karn), so a
slow vehicle or a loaded emulator is not flooded with resends it would answer anyway.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink2

NAN = math.nan
TIMEOUT = "TIMEOUT"
MAX_RTO_S = 5.0


def result_name(result: int) -> str:
    """MAV_RESULT enum name without prefix, e.g. 'TEMPORARILY_REJECTED'."""
    entry = mavlink2.enums["MAV_RESULT"].get(result)
    return entry.name.removeprefix("MAV_RESULT_") if entry else f"RESULT_{result}"


def command_name(command: int) -> str:
    """MAV_CMD enum name without prefix, e.g. 'COMPONENT_ARM_DISARM'."""
    entry = mavlink2.enums["MAV_CMD"].get(command)
    return entry.name.removeprefix("MAV_CMD_") if entry else f"CMD_{command}"


@dataclass
class Command:
    """A command to send: MAV_CMD id, 7 params, and a callback fed (result name, now)."""

    command: int
    params: tuple[float, ...]
    on_done: Callable[[str, float], None] | None = None
    label: str = ""
    attempts_sent: int = 0
    first_sent_s: float = 0.0
    last_sent_s: float = -math.inf
    in_progress: bool = False


@dataclass
class CommandRecord:
    """What happened to one command: for the summary."""

    time_s: float
    command: str
    result: str
    attempts: int
    label: str = ""


@dataclass
class CommandQueue:
    """FIFO of commands for one vehicle (target sysid/compid), one in flight at a time."""

    target_system: int
    target_component: int = 1
    retry_s: float = 0.5
    attempts: int = 4
    in_progress_timeout_s: float = 10.0
    queue: deque = field(default_factory=deque)
    log: list[CommandRecord] = field(default_factory=list)
    resends: int = 0
    srtt_s: float | None = None  # smoothed ACK round trip of this vehicle's link
    rttvar_s: float = 0.0

    @property
    def rto_s(self) -> float:
        """The current retry timeout (before backoff)."""
        if self.srtt_s is None:
            return self.retry_s
        return min(MAX_RTO_S, max(self.retry_s, self.srtt_s + 4.0 * self.rttvar_s))

    def _sample_rtt(self, rtt: float) -> None:
        if self.srtt_s is None:
            self.srtt_s, self.rttvar_s = rtt, rtt / 2.0
        else:
            self.rttvar_s = 0.75 * self.rttvar_s + 0.25 * abs(self.srtt_s - rtt)
            self.srtt_s = 0.875 * self.srtt_s + 0.125 * rtt

    def push(
        self,
        command: int,
        params: tuple[float, ...] = (),
        on_done: Callable[[str, float], None] | None = None,
        label: str = "",
    ) -> None:
        """Queue `command` with up to 7 params (missing ones are NaN, as PX4 clients send)."""
        p = tuple(float(x) for x in params) + (NAN,) * (7 - len(params))
        self.queue.append(Command(command, p, on_done, label or command_name(command)))

    def clear(self) -> None:
        """Forget queued and in-flight commands (their callbacks are not called)."""
        self.queue.clear()

    @property
    def busy(self) -> bool:
        """True while a command is queued or in flight."""
        return bool(self.queue)

    def poll(self, now: float) -> list[mavlink2.MAVLink_message]:
        """Messages due now: the head command's first send or a resend; finishes timeouts."""
        if not self.queue:
            return []
        cmd = self.queue[0]
        if cmd.in_progress:
            if now - cmd.last_sent_s > self.in_progress_timeout_s:
                self._finish(cmd, TIMEOUT, now)
            return []
        if now - cmd.last_sent_s < self.rto_s * min(4.0, 1.5 ** max(0, cmd.attempts_sent - 1)):
            return []  # resends back off: rto, x1.5, x2.25, ... up to x4
        if cmd.attempts_sent >= self.attempts:
            self._finish(cmd, TIMEOUT, now)
            return self.poll(now)
        if cmd.attempts_sent == 0:
            cmd.first_sent_s = now
        else:
            self.resends += 1
        msg = mavlink2.MAVLink_command_long_message(
            self.target_system,
            self.target_component,
            cmd.command,
            min(cmd.attempts_sent, 255),
            *cmd.params,
        )
        cmd.attempts_sent += 1
        cmd.last_sent_s = now
        return [msg]

    def on_ack(self, msg: mavlink2.MAVLink_message, now: float) -> None:
        """Feed a COMMAND_ACK; ends the head command if it matches."""
        if not self.queue or self.queue[0].command != msg.command:
            return
        cmd = self.queue[0]
        if cmd.attempts_sent == 1 and not cmd.in_progress:  # unambiguous: one send, one answer
            self._sample_rtt(max(0.0, now - cmd.first_sent_s))
        if msg.result == mavlink2.MAV_RESULT_IN_PROGRESS:
            cmd.in_progress = True
            cmd.last_sent_s = now
            return
        self._finish(cmd, result_name(msg.result), now)

    def _finish(self, cmd: Command, result: str, now: float) -> None:
        self.queue.popleft()
        self.log.append(CommandRecord(now, command_name(cmd.command), result, cmd.attempts_sent,
                                      cmd.label))
        if cmd.on_done is not None:
            cmd.on_done(result, now)
