"""Radio channel: which transmissions are lost.

Each transmission is lost independently with probability `loss`. For D2D the loss may also
grow with distance: per transmission p(d) = loss + (edge_loss - loss) * (d / r)^2 for a link
of length d <= r, so `edge_loss` is reached at the edge of the coverage radius r. A lost
transmission is still spent; a multi-leg inquiry delivers only if all its legs arrive.

`latency_ms` / `jitter_ms` act on the live wire only (`mavswarm.twin.radio`: each frame is
delayed by latency + U(-jitter, +jitter)); the offline round is synchronous, so they do not
change its outcome.

Retries (dt only): a leg (a DT uplink report, a DT downlink move) is tried up to `retries`
times within the round, each try one transmission, and is delivered if any try arrives, so
P(leg lost) = loss^retries. One uniform u per leg drives all its tries (the draw layout of
retries = 1): the first n tries fail iff u >= 1 - loss^n, so the leg takes the smallest
n >= 1 with u < 1 - loss^n tries (at most `retries`) and is lost iff u >= 1 - loss^retries.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

MAX_RETRIES = 16


@dataclass(frozen=True)
class ChannelConfig:
    """Loss probabilities per transmission, each in [0, 1]."""

    loss: float = 0.0
    d2d_edge_loss: float | None = None
    retries: int = 1
    latency_ms: float = 0.0
    jitter_ms: float = 0.0

    def __post_init__(self) -> None:
        for name in ("loss", "d2d_edge_loss"):
            value = getattr(self, name)
            if value is not None and not 0.0 <= value <= 1.0:
                raise ValueError(f"channel.{name} must be within [0, 1], got {value!r}")
        check_delay("channel", self.latency_ms, self.jitter_ms)
        if isinstance(self.retries, bool) or not (isinstance(self.retries, int | np.integer)
                                                  and 1 <= self.retries <= MAX_RETRIES):
            raise ValueError(f"channel.retries must be an integer in [1, {MAX_RETRIES}], "
                             f"got {self.retries!r}")

    def leg_keeps(self) -> np.ndarray:
        """(retries,) float64: a leg's first n tries all fail iff its uniform >= keeps[n-1]
        (keeps[n-1] = 1 - loss^n; keeps[0] is exactly 1 - loss)."""
        return 1.0 - float(self.loss) ** np.arange(1, int(self.retries) + 1, dtype=np.float64)

    @property
    def edge_loss_or_nan(self) -> float:
        """d2d_edge_loss as a float for the compiled kernels (NaN: no distance dependence)."""
        return float("nan") if self.d2d_edge_loss is None else float(self.d2d_edge_loss)

    @property
    def lossless(self) -> bool:
        """True when nothing can ever be lost."""
        return self.loss == 0.0 and not self.d2d_edge_loss

    def leg_loss(self, distance_m: np.ndarray | None = None, radius_m: float = 1.0) -> np.ndarray:
        """Per-transmission loss probability (distance-dependent for D2D when configured)."""
        if distance_m is None or self.d2d_edge_loss is None:
            return np.asarray(self.loss, dtype=float)
        frac = np.clip(np.asarray(distance_m, dtype=float) / radius_m, 0.0, 1.0) ** 2
        return self.loss + (self.d2d_edge_loss - self.loss) * frac


MAX_LATENCY_MS = 10_000.0


def check_delay(section: str, latency_ms: float, jitter_ms: float) -> None:
    """latency_ms in [0, MAX_LATENCY_MS], jitter_ms in [0, latency_ms] (ValueError naming the
    key otherwise; NaN fails both)."""
    if not 0.0 <= latency_ms <= MAX_LATENCY_MS:
        raise ValueError(f"{section}.latency_ms must be within [0, {MAX_LATENCY_MS:g}], got "
                         f"{latency_ms!r}")
    if not 0.0 <= jitter_ms <= latency_ms:
        raise ValueError(f"{section}.jitter_ms must be within [0, latency_ms = {latency_ms:g}], "
                         f"got {jitter_ms!r}")


def delivered(uniform: np.ndarray, leg_loss: np.ndarray | float, legs: int) -> np.ndarray:
    """Which multi-leg transfers arrive, given one U(0,1) draw per transfer."""
    return uniform < (1.0 - np.asarray(leg_loss, dtype=float)) ** legs


@njit(cache=True, inline="always")
def leg_tries(u: float, keeps: np.ndarray) -> int:
    """Tries a leg with uniform u takes (see the module docstring); it arrived iff
    u < keeps[-1]."""
    for n in range(keeps.size - 1):
        if u < keeps[n]:
            return n + 1
    return keeps.size


@njit(cache=True, inline="always")
def keep_probability(loss: float, edge_loss: float, d2: float, radius_m: float,
                     legs: int) -> float:
    """P(all `legs` transmissions of a transfer arrive) for a link of squared length d2
    (`edge_loss` NaN: the plain per-transmission `loss`)."""
    p = loss
    if not np.isnan(edge_loss):
        frac = min(np.sqrt(d2) / radius_m, 1.0)
        p = loss + (edge_loss - loss) * frac * frac
    return (1.0 - p) ** legs
