"""One round of the swarm for every run at once: exchange, bests, velocity, next targets.

Both the offline engine and the live twin server call `swarm_round`; it is the only place
Algorithm 1's round is put together: the scheme's exchange (compiled for the built-in
schemes), the total-budget gate, then the compiled PSO update (`pso.update`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from mavswarm.core.pso import PsoParams, SwarmState, draw_coefficients, update
from mavswarm.core.rng import BatchRng
from mavswarm.core.scheme_api import RoundView
from mavswarm.core.schemes import SchemeConfig, make_scheme


@dataclass(frozen=True)
class RoundOutput:
    """Result of one round: next state; target_m (R,N,2) (current position where not moving);
    move (R,N) who gets a new move; tx (R,) transmissions spent this round; executed (R,)
    False where the total budget stopped the run before this round."""

    state: SwarmState
    target_m: np.ndarray
    move: np.ndarray
    tx: np.ndarray
    executed: np.ndarray


def swarm_round(
    state: SwarmState,
    pos_m: np.ndarray,
    d_hat_m: np.ndarray,
    present: np.ndarray,
    scheme: SchemeConfig,
    pso: PsoParams,
    rng: BatchRng,
    spent_tx: np.ndarray,
    active: np.ndarray | None = None,
    bounds_m: tuple[float, float] | None = None,
) -> RoundOutput:
    """Run round t from positions (R,N,2), readings (R,N) and present (R,N).

    spent_tx (R,) is what each run spent before; a run whose round would exceed
    scheme.budget_total (or that is not `active`) does not execute. bounds_m = (width, height)
    clamps targets to the map.
    """
    pos_m = np.ascontiguousarray(pos_m, dtype=np.float64)
    d_hat_m = np.ascontiguousarray(d_hat_m, dtype=np.float64)
    present = np.ascontiguousarray(present, dtype=np.bool_)
    R, N = d_hat_m.shape
    t = state.t + 1
    sch = make_scheme(scheme)
    view = RoundView(t, pos_m, d_hat_m, present, state.report_d_m, state.report_pos_m,
                     state.scheme_memory)
    ex = sch.exchange(view, rng).checked(scheme.kind, R, N)
    executed = np.ones(R, dtype=bool) if active is None else np.array(active, dtype=bool)
    if scheme.budget_total is not None:
        executed &= spent_tx + ex.tx <= scheme.budget_total
    r = draw_coefficients(pso, rng, N)
    new, target = update(state, pos_m, d_hat_m, ex.fresh, ex.heard_d_m, ex.heard_pos_m,
                         ex.move, executed, r, pso, bounds_m)
    new = replace(new, t=t, scheme_memory=ex.memory)
    move = ex.move & executed[:, None]
    return RoundOutput(new, target, move, np.where(executed, ex.tx, 0), executed)
