"""Progress of long work on stderr: a live bar on a terminal, plain lines otherwise.

On a terminal (stderr is a TTY) a tqdm bar, as before. Anywhere else (a log file, CI, a pipe)
one plain line every `every` steps (default ~5% of the total) and at the end, never a carriage
return. `phases` reports a fleet's start-up / landing as it happens: a line whenever the
number of vehicles past a milestone changes (at most one line per `min_gap_s`).
`--quiet` maps to `enabled=False`: progress only; errors and closing lines are printed by
the commands themselves.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Sequence
from typing import TextIO

# the twin's vehicle phases in start-up order, and the milestone a vehicle has passed in each
STARTUP_ORDER = ("connecting", "preflight", "arming", "climbing", "streaming", "ready")
STARTUP_MILESTONES = (("connected", "preflight"), ("armed", "climbing"),
                      ("took off", "streaming"), ("offboard", "ready"))


class Progress:
    """Steps done out of `total` (None: unknown), described by `desc`."""

    def __init__(self, total: int | None, desc: str, enabled: bool = True,
                 stream: TextIO | None = None, every: int | None = None,
                 unit: str = "round", min_gap_s: float = 1.0) -> None:
        self.total, self.desc, self.enabled, self.unit = total, desc, enabled, unit
        self.stream = stream if stream is not None else sys.stderr
        self.tty = enabled and _isatty(self.stream)
        self.every = every or (max(1, math.ceil(total / 20)) if total else 10)
        self.done = 0
        self.min_gap_s = min_gap_s
        self._next = self.every
        self._printed = 0
        self._bar = None
        self._status = ""
        self._t0 = time.monotonic()
        self._phase_key: tuple | None = None
        self._phase_t = -math.inf

    # ---- steps --------------------------------------------------------------------------
    def update(self, n: int = 1, status: str = "") -> None:
        """`n` more steps done; `status` is shown with the bar / the next plain line."""
        self.done += n
        self._status = status or self._status
        if not self.enabled:
            return
        if self.tty:
            bar = self._tqdm()
            if status:
                bar.set_postfix_str(status, refresh=False)
            bar.update(n)
            return
        if self.done >= self._next or (self.total is not None and self.done >= self.total):
            self._line()
            while self._next <= self.done:
                self._next += self.every

    def _line(self) -> None:
        self._printed = self.done
        pct = f" ({self.done / self.total:.0%})" if self.total else ""
        of = f"/{self.total}" if self.total is not None else ""
        status = f"  {self._status}" if self._status else ""
        self.write(f"{self.desc}: {self.done}{of} {self.unit}s{pct}, "
                   f"{time.monotonic() - self._t0:.1f} s{status}")

    def _tqdm(self):
        if self._bar is None:
            from tqdm import tqdm

            self._bar = tqdm(total=self.total, desc=self.desc, unit=self.unit, file=self.stream,
                             dynamic_ncols=True)
        return self._bar

    # ---- lines --------------------------------------------------------------------------
    def write(self, text: str) -> None:
        """One line of progress (above the bar on a terminal); nothing when disabled."""
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.write(text, file=self.stream)
        else:
            print(text, file=self.stream, flush=True)

    def phases(self, stage: str, phases: Sequence[str], lost: int = 0, final: bool = False) -> None:
        """Report where a fleet is in `stage` ("start-up" or "landing"), one entry per vehicle.

        Start-up: how many vehicles have connected, armed, taken off and entered OFFBOARD;
        landing: how many are landing and done. A line when a count changes (throttled to
        `min_gap_s`), and always when `final`.
        """
        n = len(phases)
        if stage == "landing":
            counts = [("landing", sum(p == "landing" for p in phases)),
                      ("landed", sum(p == "done" for p in phases))]
        else:
            rank = [STARTUP_ORDER.index(p) if p in STARTUP_ORDER else -1 for p in phases]
            counts = [(name, sum(r >= STARTUP_ORDER.index(ph) for r in rank))
                      for name, ph in STARTUP_MILESTONES]
        failed = sum(p == "failed" for p in phases)
        extra = [("failed", failed)] if failed else []
        extra += [("lost", lost)] if lost else []
        key = (stage, *counts, *extra)
        now = time.monotonic()
        if key == self._phase_key or (not final and now - self._phase_t < self.min_gap_s):
            return
        self._phase_key, self._phase_t = key, now
        body = ", ".join(f"{name} {c}/{n}" for name, c in counts + extra)
        self.write(f"{stage}: {body}")

    def close(self) -> None:
        """End the bar (terminal) or print the last plain line if not printed yet."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        elif self.enabled and not self.tty and self.done > self._printed:
            self._line()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _isatty(stream: TextIO) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False
