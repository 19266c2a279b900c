"""Networking schemes: who hears whom in a round, and the radio transmissions it costs.

An inquiry "i asks j" delivers (p_j, d_hat_j) to i only.
- d2d (radius r): i inquires every j != i within r; 2 transmissions per inquiry, so a full
  exchange among I agents costs 2I(I-1).
- bs (K): i inquires K distinct random j != i through the base station; 4 transmissions per
  inquiry (4KI per round, full exchange 4I(I-1)).
- dt: every UAV uplinks its reading to its twin and the twin downlinks the move: 2 per served
  agent (2I per round); the twins share all reports on the edge server, so every twin knows
  the global best of the reports it holds.
Per-round budget: bs gives each agent K = min(K, floor(cap / 4I)); where not even one each
fits, floor(cap / 4) randomly chosen agents make one inquiry. dt serves at most floor(cap / 2)
random agents; unserved dt agents hold position. d2d serves floor(cap / 2) of its inquiries,
chosen at random, when geometry offers more (up to 400 agents).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mavswarm.core.channel import ChannelConfig, delivered
from mavswarm.core.neighbors import d2d_heard
from mavswarm.core.rng import BatchRng
from mavswarm.core.vec import gather, where_vec

SCHEMES = ("d2d", "bs", "dt")
TX_PER_INQUIRY = {"d2d": 2, "bs": 4}
TX_PER_DT_AGENT = 2
_FLOYD_MAX_K = 24


@dataclass(frozen=True)
class SchemeConfig:
    """A networking scheme with its budget and channel. `k=None` means every other agent."""

    kind: str = "dt"
    radius_m: float = 50.0
    k: int | None = 1
    budget_per_round: int | None = None
    budget_total: int | None = None
    channel: ChannelConfig = ChannelConfig()

    def __post_init__(self) -> None:
        if self.kind not in SCHEMES:
            raise ValueError(f"scheme.kind must be one of {SCHEMES}, got {self.kind!r}")
        if not 0 < self.radius_m <= 1e7:
            raise ValueError(f"scheme.radius_m must be in (0, 1e7], got {self.radius_m!r}")
        if self.k is not None and self.k < 1:
            raise ValueError(f"scheme.k must be >= 1, got {self.k!r}")
        for name in ("budget_per_round", "budget_total"):
            value = getattr(self, name)
            if value is not None and not 0 <= value < 2**62:  # int64 counters
                raise ValueError(f"scheme.{name} must be in [0, 2^62), got {value!r}")


@dataclass(frozen=True)
class Exchange:
    """One round's exchange, all shaped (R, N) unless noted.

    heard_d_m/heard_pos_m: best reading delivered to each agent (+inf if none) and where;
    fresh: agents whose own new reading reached the decision side; move: agents that receive
    a new move; report_d_m/report_pos_m: reports held by the decision side afterwards;
    tx (R,): radio transmissions spent (lost ones included).
    """

    heard_d_m: np.ndarray
    heard_pos_m: np.ndarray
    fresh: np.ndarray
    move: np.ndarray
    report_d_m: np.ndarray
    report_pos_m: np.ndarray
    tx: np.ndarray


def exchange(
    cfg: SchemeConfig,
    pos_m: np.ndarray,
    d_hat_m: np.ndarray,
    present: np.ndarray,
    report_d_m: np.ndarray,
    report_pos_m: np.ndarray,
    rng: BatchRng,
) -> Exchange:
    """Apply scheme `cfg` to round-t positions (R,N,2), readings (R,N) and present mask (R,N)."""
    if cfg.kind == "dt":
        return _dt(cfg, pos_m, d_hat_m, present, report_d_m, report_pos_m, rng)
    if cfg.kind == "bs":
        d, src, inq = _bs(cfg, d_hat_m, present, rng)
    else:
        cap = None if cfg.budget_per_round is None else \
            cfg.budget_per_round // TX_PER_INQUIRY["d2d"]
        h = d2d_heard(pos_m, d_hat_m, present, cfg.radius_m, cfg.channel, rng, cap)
        d, src, inq = h.d_m, h.src, h.inquiries
    heard_pos = gather(pos_m, src)
    return Exchange(
        heard_d_m=d,
        heard_pos_m=heard_pos,
        fresh=present.copy(),
        move=present.copy(),
        report_d_m=np.where(present, d_hat_m, report_d_m),
        report_pos_m=where_vec(present, pos_m, report_pos_m),
        tx=TX_PER_INQUIRY[cfg.kind] * inq,
    )


def _random_subset(rng: BatchRng, eligible: np.ndarray, m: int) -> np.ndarray:
    """(R,N) mask of m agents drawn at random among `eligible` (all of them if fewer)."""
    keys = np.where(eligible, rng.random("budget", eligible.shape[1:]), np.inf)
    if m >= eligible.shape[1]:
        return eligible.copy()
    kth = np.partition(keys, m, axis=1)[:, m : m + 1] if m > 0 else np.full_like(keys[:, :1], 0)
    return eligible & (keys < kth)


def _dt(cfg, pos_m, d_hat_m, present, report_d_m, report_pos_m, rng) -> Exchange:
    served = present
    if cfg.budget_per_round is not None:
        served = _random_subset(rng, present, cfg.budget_per_round // TX_PER_DT_AGENT)
    u = None if cfg.channel.lossless else rng.random("channel", (present.shape[1], 2))
    up = served if u is None else served & delivered(u[..., 0], cfg.channel.loss, 1)
    down = served if u is None else served & delivered(u[..., 1], cfg.channel.loss, 1)
    rep_d = np.where(up, d_hat_m, report_d_m)
    rep_pos = where_vec(up, pos_m, report_pos_m)
    j = np.argmin(rep_d, axis=1)
    g_d = gather(rep_d, j[:, None])
    g_pos = gather(rep_pos, j[:, None])
    return Exchange(
        heard_d_m=np.broadcast_to(g_d, rep_d.shape),
        heard_pos_m=np.broadcast_to(g_pos, rep_pos.shape),
        fresh=up,
        move=up & down,
        report_d_m=rep_d,
        report_pos_m=rep_pos,
        tx=TX_PER_DT_AGENT * served.sum(axis=1),
    )


def bs_inquiries_per_agent(cfg: SchemeConfig, agents: int) -> int:
    """K after the per-round budget: min(K, I-1, floor(cap / 4I)); 0 means not one each."""
    k = agents - 1 if cfg.k is None else min(cfg.k, agents - 1)
    if cfg.budget_per_round is not None:
        k = min(k, cfg.budget_per_round // (TX_PER_INQUIRY["bs"] * agents))
    return max(k, 0)


def _bs(cfg, d_hat_m, present, rng) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    R, N = d_hat_m.shape
    if not present.all():
        if R != 1:
            raise ValueError("bs with absent agents is supported for runs = 1 only")
        return _bs_compressed(cfg, d_hat_m, present, rng)
    k = bs_inquiries_per_agent(cfg, N)
    asking = np.ones((R, N), dtype=bool)
    if k == 0 and N > 1 and cfg.budget_per_round:
        asking = _random_subset(rng, asking, cfg.budget_per_round // TX_PER_INQUIRY["bs"])
        k = 1
    if k == 0:
        return np.full((R, N), np.inf), np.zeros((R, N), dtype=np.int64), np.zeros(R, np.int64)
    if k == N - 1 and asking.all() and cfg.channel.lossless:
        best, src = _best_of_others(d_hat_m)
        return best, src, np.full(R, N * k, dtype=np.int64)
    picks = bs_picks(rng, R, N, k)
    ok = np.broadcast_to(asking[..., None], picks.shape)
    if not cfg.channel.lossless:
        ok = ok & delivered(rng.random("channel", (N, k)), cfg.channel.loss, 4)
    vals = np.where(ok, gather(d_hat_m, picks), np.inf)
    if k == 1:
        return vals[..., 0], picks[..., 0], asking.sum(axis=1)
    j = np.argmin(vals, axis=2)[..., None]
    best = np.take_along_axis(vals, j, axis=2)[..., 0]
    src = np.take_along_axis(picks, j, axis=2)[..., 0]
    return best, src, asking.sum(axis=1) * k


def _best_of_others(d_hat_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Full exchange: each agent's best among all others (the run's best, or its second)."""
    two = np.argpartition(d_hat_m, 1, axis=1)[:, :2] if d_hat_m.shape[1] > 2 else \
        np.argsort(d_hat_m, axis=1)[:, :2]
    d2 = np.take_along_axis(d_hat_m, two, 1)
    swap = d2[:, 1] < d2[:, 0]
    first = np.where(swap, two[:, 1], two[:, 0])
    second = np.where(swap, two[:, 0], two[:, 1])
    is_first = np.arange(d_hat_m.shape[1])[None, :] == first[:, None]
    src = np.where(is_first, second[:, None], first[:, None])
    return gather(d_hat_m, src), src


def _bs_compressed(cfg, d_hat_m, present, rng):
    idx = np.flatnonzero(present[0])
    d = np.full(d_hat_m.shape, np.inf)
    src = np.zeros(d_hat_m.shape, dtype=np.int64)
    if len(idx) < 2:
        return d, src, np.zeros(1, dtype=np.int64)
    sub_d, sub_src, inq = _bs(cfg, d_hat_m[:, idx], np.ones((1, len(idx)), bool), rng)
    d[0, idx] = sub_d[0]
    src[0, idx] = idx[sub_src[0]]
    return d, src, inq


def bs_picks(rng: BatchRng, runs: int, agents: int, k: int) -> np.ndarray:
    """(R, N, k) indices: for each agent, k distinct uniformly random other agents."""
    N = agents
    if k >= N - 1:
        m = np.broadcast_to(np.arange(N - 1), (runs, N, N - 1))
    elif k <= _FLOYD_MAX_K:
        m = _floyd_sample(rng.random("scheme", (N, k)), N - 1)
    else:
        keys = rng.random("scheme", (N, N - 1))
        m = np.argpartition(keys, k, axis=2)[..., :k]
    own = np.arange(N)[None, :, None]
    return m + (m >= own)


def _floyd_sample(u: np.ndarray, pool: int) -> np.ndarray:
    """k distinct values from range(pool) per row from k uniforms (R,N,k): Floyd's algorithm.

    Step i (j = pool - k + i) draws t uniform in [0, j]; it takes t, or j if t was taken.
    """
    k = u.shape[-1]
    uu = np.moveaxis(u, -1, 0)
    chosen = np.empty(uu.shape, dtype=np.int32)
    for i in range(k):
        j = pool - k + i
        t = (uu[i] * (j + 1)).astype(np.int32)
        np.minimum(t, j, out=t)  # guard u * (j + 1) rounding up to j + 1
        dup = np.zeros(t.shape, dtype=bool)
        for c in range(i):
            dup |= chosen[c] == t
        chosen[i] = np.where(dup, j, t)
    return np.moveaxis(chosen, 0, -1).astype(np.int64)
