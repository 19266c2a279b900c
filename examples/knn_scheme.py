"""A networking scheme beyond the paper's three: k-nearest-neighbour D2D.

Each present agent inquires its k nearest present agents directly (whatever their
distance), 2 transmissions per inquiry, so a round costs exactly 2kI; with loss, each
inquiry arrives if both legs do (the mission's `channel.loss`, or its distance-dependent
`d2d_edge_loss` over the radius `scheme.radius_m`). Unlike radius D2D, a sparse swarm never
leaves an agent deaf, and a dense one never floods the channel.

Name it in a mission (the module must be importable: installed, or on PYTHONPATH):

    scheme:
      kind: examples.knn_scheme:KNearest
      params: {k: 4}

It is plain numpy over (runs, agents, agents) distances: fine up to a few hundred agents.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mavswarm.core.rng import BatchRng, pair_uniforms
from mavswarm.core.scheme_api import Exchange, RoundView, Scheme

TX_PER_INQUIRY = 2


@dataclass(frozen=True)
class KNearestParams:
    """k: how many nearest agents each agent inquires per round (>= 1)."""

    k: int = 3

    def __post_init__(self) -> None:
        if self.k < 1:
            raise ValueError(f"scheme.params.k must be >= 1, got {self.k!r}")


class KNearest(Scheme):
    """D2D with each agent's k nearest present agents (2 transmissions per inquiry)."""

    Params = KNearestParams

    def __init__(self, config) -> None:
        super().__init__(config)
        if config.budget_per_round is not None:
            raise ValueError("scheme.budget_per_round is not supported by KNearest, got "
                             f"{config.budget_per_round!r}")

    def exchange(self, view: RoundView, rng: BatchRng) -> Exchange:
        """Each agent hears the best reading among its k nearest present agents."""
        pos, d_hat, present = view.pos_m, view.d_hat_m, view.present
        R, N = d_hat.shape
        diff = pos[:, :, None, :] - pos[:, None, :, :]
        d2 = diff[..., 0] ** 2 + diff[..., 1] ** 2
        usable = present[:, :, None] & present[:, None, :] & ~np.eye(N, dtype=bool)
        d2 = np.where(usable, d2, np.inf)
        k = min(self.params.k, N - 1)
        if k < 1:
            return Exchange(np.full((R, N), np.inf), pos.copy(), present.copy(),
                            present.copy(), np.zeros(R, np.int64))
        nearest = np.argpartition(d2, k - 1, axis=2)[..., :k]  # (R, N, k)
        nd2 = np.take_along_axis(d2, nearest, axis=2)
        asked = np.isfinite(nd2) & present[..., None]  # fewer than k others present: fewer
        inquiries = asked.sum(axis=(1, 2))
        ch = self.config.channel
        if not ch.lossless:
            recv = np.broadcast_to(np.arange(N)[None, :, None], nearest.shape)
            u = pair_uniforms(rng.pair_keys("channel"), view.t, np.ascontiguousarray(recv),
                              np.ascontiguousarray(nearest))
            loss = np.full(nd2.shape, ch.loss)
            if ch.d2d_edge_loss is not None:
                frac = np.minimum(np.sqrt(nd2) / self.config.radius_m, 1.0)
                loss = ch.loss + (ch.d2d_edge_loss - ch.loss) * frac * frac
            asked &= u < (1.0 - loss) ** TX_PER_INQUIRY
        vals = np.where(asked, np.take_along_axis(d_hat[:, None, :].repeat(N, 1), nearest, 2),
                        np.inf)
        pick = np.argmin(vals, axis=2)[..., None]
        best = np.take_along_axis(vals, pick, 2)[..., 0]
        src = np.take_along_axis(nearest, pick, 2)[..., 0]
        heard_pos = np.take_along_axis(pos, src[..., None], axis=1)
        return Exchange(best, heard_pos, present.copy(), present.copy(),
                        TX_PER_INQUIRY * inquiries)
