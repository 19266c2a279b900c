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
fits, floor(cap / 4) randomly chosen agents make one inquiry. dt serves at most
floor(cap / (2 * channel.retries)) random agents (retries never exceed the cap); unserved dt
agents hold position. d2d serves floor(cap / 2) of its inquiries, chosen at random, when
geometry offers more.

The three are `Scheme` classes (`scheme_api`) over compiled kernels (`d2d`, `bs`, `dt`); any
other registered or "module:Class" scheme plugs in the same way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mavswarm.core.bs import TX_PER_BS_INQUIRY, bs_exchange
from mavswarm.core.channel import ChannelConfig
from mavswarm.core.d2d import TX_PER_D2D_INQUIRY, d2d_exchange
from mavswarm.core.dt import TX_PER_DT_AGENT, dt_exchange
from mavswarm.core.rng import BatchRng
from mavswarm.core.sampling import floyd_sample, random_subset
from mavswarm.core.scheme_api import (
    Exchange,
    RoundView,
    Scheme,
    register_scheme,
    registered_schemes,
    scheme_class,
)

SCHEMES = ("d2d", "bs", "dt")
TX_PER_INQUIRY = {"d2d": TX_PER_D2D_INQUIRY, "bs": TX_PER_BS_INQUIRY}
_NO_DRAWS3 = np.zeros((1, 1, 1), np.float32)  # stands for draws a kernel does not read
__all__ = ["SCHEMES", "TX_PER_DT_AGENT", "TX_PER_INQUIRY", "Exchange", "RoundView", "Scheme",
           "SchemeConfig", "bs_inquiries_per_agent", "bs_picks", "exchange", "make_scheme",
           "register_scheme", "registered_schemes"]


@dataclass(frozen=True)
class SchemeConfig:
    """A networking scheme with its budget and channel. `k=None` means every other agent.

    `kind`: a registered name (d2d, bs, dt, or one a plug-in registered) or
    "package.module:ClassName"; `params`: that scheme's own parameters (a mapping in the
    mission; held as the scheme's validated `Params` dataclass after construction).
    """

    kind: str = "dt"
    radius_m: float = 50.0
    k: int | None = 1
    budget_per_round: int | None = None
    budget_total: int | None = None
    channel: ChannelConfig = ChannelConfig()
    params: dict | None = None

    def __post_init__(self) -> None:
        cls = scheme_class(self.kind)
        if not 0 < self.radius_m <= 1e7:
            raise ValueError(f"scheme.radius_m must be in (0, 1e7], got {self.radius_m!r}")
        if self.k is not None and self.k < 1:
            raise ValueError(f"scheme.k must be >= 1, got {self.k!r}")
        for name in ("budget_per_round", "budget_total"):
            value = getattr(self, name)
            if value is not None and not 0 <= value < 2**62:  # int64 counters
                raise ValueError(f"scheme.{name} must be in [0, 2^62), got {value!r}")
        object.__setattr__(self, "params", cls.parse_params(self.params))
        object.__setattr__(self, "_scheme_class", cls)
        cls(self)  # a scheme may refuse settings it does not support, at load time


def make_scheme(cfg: SchemeConfig) -> Scheme:
    """The Scheme object for `cfg`."""
    return cfg._scheme_class(cfg)


def exchange(
    cfg: SchemeConfig,
    pos_m: np.ndarray,
    d_hat_m: np.ndarray,
    present: np.ndarray,
    report_d_m: np.ndarray,
    report_pos_m: np.ndarray,
    rng: BatchRng,
    t: int = 1,
) -> Exchange:
    """Apply scheme `cfg` to round-t positions (R,N,2), readings (R,N) and present mask (R,N)."""
    view = RoundView(t, pos_m, d_hat_m, present, report_d_m, report_pos_m)
    return make_scheme(cfg).exchange(view, rng)


def _exchange(out: tuple) -> Exchange:
    return Exchange(*out)


@register_scheme("dt")
class DigitalTwin(Scheme):
    """The paper's digital twins on one edge server (2 transmissions per served agent)."""

    def exchange(self, view: RoundView, rng: BatchRng) -> Exchange:
        """Uplinks, the edge server's global best, downlinks."""
        cfg, present = self.config, view.present
        served = present
        if cfg.budget_per_round is not None:
            served = random_subset(present, rng.random32("budget", present.shape[1:]),
                                   cfg.budget_per_round // (TX_PER_DT_AGENT *
                                                            cfg.channel.retries))
        lossy = not cfg.channel.lossless
        u = rng.random32("channel", (present.shape[1], 2)) if lossy else _NO_DRAWS3
        return _exchange(dt_exchange(view.pos_m, view.d_hat_m, view.report_d_m,
                                     view.report_pos_m, served, u, lossy,
                                     cfg.channel.leg_keeps()))


def _one_try_only(cfg: SchemeConfig) -> None:
    """Refuse channel.retries > 1 for a scheme whose inquiry is one draw over several legs."""
    if cfg.channel.retries != 1:
        raise ValueError(f"scheme.channel.retries > 1 is supported by scheme.kind dt only "
                         f"(a {cfg.kind} inquiry is one draw over all its legs), got "
                         f"{cfg.channel.retries!r}")


def bs_inquiries_per_agent(cfg: SchemeConfig, agents: int) -> int:
    """K after the per-round budget: min(K, I-1, floor(cap / 4I)); 0 means not one each."""
    k = agents - 1 if cfg.k is None else min(cfg.k, agents - 1)
    if cfg.budget_per_round is not None:
        k = min(k, cfg.budget_per_round // (TX_PER_BS_INQUIRY * max(agents, 1)))
    return max(k, 0)


@register_scheme("bs")
class BaseStation(Scheme):
    """Cellular inquiries through the base station (4 transmissions per inquiry)."""

    def __init__(self, config: SchemeConfig) -> None:
        _one_try_only(config)
        super().__init__(config)

    def exchange(self, view: RoundView, rng: BatchRng) -> Exchange:
        """K random inquiries per agent (fewer under a per-round budget)."""
        cfg, present = self.config, view.present
        R, N = present.shape
        n_p = np.count_nonzero(present, axis=1)
        k_run = n_p - 1 if cfg.k is None else np.minimum(cfg.k, n_p - 1)
        if cfg.budget_per_round is not None:  # bs_inquiries_per_agent, per run
            k_run = np.minimum(k_run, cfg.budget_per_round // (TX_PER_BS_INQUIRY *
                                                               np.maximum(n_p, 1)))
        k_run = np.maximum(k_run, 0).astype(np.int64)
        asking = present
        need = (k_run == 0) & (n_p > 1)
        if cfg.budget_per_round and need.any():  # not one each fits: random agents ask once
            sub = random_subset(present, rng.random32("budget", (N,)),
                                cfg.budget_per_round // TX_PER_BS_INQUIRY)
            asking = np.where(need[:, None], sub, present)
            k_run = np.where(need, 1, k_run)
        kd = int(k_run.max(initial=0))
        picking = (k_run > 0) & (k_run < n_p - 1)
        u_pick = rng.random32("scheme", (N, kd)) if picking.any() else _NO_DRAWS3
        lossy = not cfg.channel.lossless and kd > 0
        u_chan = rng.random32("channel", (N, kd)) if lossy else _NO_DRAWS3
        keep = (1.0 - cfg.channel.loss) ** TX_PER_BS_INQUIRY
        return _exchange(bs_exchange(view.pos_m, view.d_hat_m, present, asking, k_run,
                                     u_pick, u_chan, lossy, keep))


def bs_picks(rng: BatchRng, runs: int, agents: int, k: int) -> np.ndarray:
    """(R, N, k) indices: for each agent, k distinct uniformly random other agents (the
    sampling the bs kernel makes from the same draws)."""
    N = agents
    if k >= N - 1:
        return np.broadcast_to(np.arange(N - 1), (runs, N, N - 1)) + \
            (np.arange(N - 1)[None, None, :] >= np.arange(N)[None, :, None])
    m = floyd_sample(rng.random32("scheme", (N, k)), N - 1)
    return m + (m >= np.arange(N)[None, :, None])


@register_scheme("d2d")
class DeviceToDevice(Scheme):
    """Direct links to every agent within radius_m (2 transmissions per inquiry)."""

    def __init__(self, config: SchemeConfig) -> None:
        _one_try_only(config)
        super().__init__(config)

    def exchange(self, view: RoundView, rng: BatchRng) -> Exchange:
        """Exact radius neighbourhoods by the compiled cell search."""
        cfg, present = self.config, view.present
        R, N = present.shape
        cap = -1 if cfg.budget_per_round is None else cfg.budget_per_round // \
            TX_PER_D2D_INQUIRY
        lossy = not cfg.channel.lossless
        chan = rng.pair_keys("channel") if lossy else np.zeros(R, np.uint64)
        budget = rng.pair_keys("budget") if cap >= 0 else np.zeros(R, np.uint64)
        ch = cfg.channel
        return _exchange(d2d_exchange(view.pos_m, view.d_hat_m, present, float(cfg.radius_m),
                                      float(ch.loss), ch.edge_loss_or_nan, lossy, chan,
                                      int(view.t), int(cap), budget))

