"""Algorithm 1 of the paper (modified PSO) as pure functions on batched arrays.

Shapes: R runs, N agents. Positions `(R, N, 2)` in metres, readings `(R, N)` in metres.
The functions see only what an agent may know (its position, its reading and the readings
it heard); the true spill position never enters here, only `metrics` reads it.

A round is `tell` (fold in the new reading and what was heard), `draw_coefficients`,
`ask` (velocity update eq. (1) with the |v| <= v_max rescaling, target eq. (2)), and
`commit` (keep the new velocity only for agents that really moved).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from mavswarm.core.rng import BatchRng
from mavswarm.core.vec import as_complex, as_vec, where_vec

RANDOM_KINDS = ("uniform", "uniform2", "normal")


@dataclass(frozen=True)
class PsoParams:
    """PSO constants.

    `random`: how r1, r2 are drawn each round per agent. `uniform` (default): one scalar
    U(0,1) each; `uniform2`: U(0,1) per axis; `normal`: N(0,1) scalars, the paper's literal
    "(r1, r2) ~ N^2" (with it the swarm does not converge: negative weights push agents
    away from their bests; kept for comparison). `inertia` w multiplies v^t (the paper: 1).
    """

    c1: float = 2.0
    c2: float = 2.0
    inertia: float = 1.0
    v_max_m: float = 5.0
    random: str = "uniform"

    def __post_init__(self) -> None:
        if self.random not in RANDOM_KINDS:
            raise ValueError(f"pso.random must be one of {RANDOM_KINDS}, got {self.random!r}")
        if not 0 < self.v_max_m <= 1e4:
            raise ValueError(f"pso.v_max_m must be in (0, 10000], got {self.v_max_m!r}")
        for name in ("c1", "c2", "inertia"):  # bounded: larger ones overflow to inf, then NaN
            if not 0 <= getattr(self, name) <= 100:
                raise ValueError(f"pso.{name} must be in [0, 100], got {getattr(self, name)!r}")


@dataclass(frozen=True)
class SwarmState:
    """What the decision side knows, per run and agent.

    vel_m (R,N,2) last velocity; best_d_m/best_pos_m personal best reading and where;
    nbest_d_m/nbest_pos_m best reading heard so far (neighbourhood best, historical) and
    where; report_d_m/report_pos_m each agent's last report known to the decision side
    (used by the DT scheme, whose twins keep the last uplink).
    """

    vel_m: np.ndarray
    best_d_m: np.ndarray
    best_pos_m: np.ndarray
    nbest_d_m: np.ndarray
    nbest_pos_m: np.ndarray
    report_d_m: np.ndarray
    report_pos_m: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        """(runs, agents)."""
        return self.best_d_m.shape


def init_swarm(pos_m: np.ndarray, d_hat_m: np.ndarray) -> SwarmState:
    """Algorithm 1 lines 2-5: bests start at each agent's first reading; v0 = 0."""
    pos = np.asarray(pos_m, dtype=float)
    d = np.asarray(d_hat_m, dtype=float)
    return SwarmState(
        vel_m=np.zeros_like(pos),
        best_d_m=d.copy(),
        best_pos_m=pos.copy(),
        nbest_d_m=d.copy(),
        nbest_pos_m=pos.copy(),
        report_d_m=d.copy(),
        report_pos_m=pos.copy(),
    )


def tell(
    state: SwarmState,
    pos_m: np.ndarray,
    d_hat_m: np.ndarray,
    fresh: np.ndarray,
    heard_d_m: np.ndarray,
    heard_pos_m: np.ndarray,
) -> SwarmState:
    """Fold round-t knowledge into the bests (Algorithm 1 lines 8-15).

    fresh (R,N): agents whose own reading d_hat_m reached the decision side this round.
    heard_d_m (R,N): best reading heard this round (+inf if none), at heard_pos_m (R,N,2).
    Bests only ever improve; p_g is stored with g (the paper's listing forgets it).
    """
    own = fresh & (d_hat_m < state.best_d_m)
    heard = heard_d_m < state.nbest_d_m
    return replace(
        state,
        best_d_m=np.where(own, d_hat_m, state.best_d_m),
        best_pos_m=where_vec(own, pos_m, state.best_pos_m),
        nbest_d_m=np.where(heard, heard_d_m, state.nbest_d_m),
        nbest_pos_m=where_vec(heard, heard_pos_m, state.nbest_pos_m),
    )


def draw_coefficients(
    params: PsoParams, rng: BatchRng, agents: int
) -> tuple[np.ndarray, np.ndarray]:
    """r1, r2 for one round, each (R,N,1) (scalar per agent) or (R,N,2) for `uniform2`."""
    if params.random == "uniform":
        r = rng.random("pso", (agents, 2))
        return r[..., 0:1], r[..., 1:2]
    if params.random == "uniform2":
        r = rng.random("pso", (agents, 4))
        return r[..., 0:2], r[..., 2:4]
    r = rng.normal("pso", (agents, 2))
    return r[..., 0:1], r[..., 1:2]


def ask(
    state: SwarmState, pos_m: np.ndarray, params: PsoParams, r1: np.ndarray, r2: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (1) with |v| clamped to v_max by rescaling, then eq. (2).

    Returns (vel (R,N,2), target (R,N,2)).
    """
    if r1.shape[-1] == 1:  # one scalar per agent: 2-D vectors as complex numbers (fast path)
        zp = as_complex(pos_m)
        v = as_complex(state.best_pos_m) - zp
        v *= (params.c1 * r1[..., 0]).astype(np.complex128)
        t = as_complex(state.nbest_pos_m) - zp
        t *= (params.c2 * r2[..., 0]).astype(np.complex128)
        v += t
        v += as_complex(state.vel_m) if params.inertia == 1 else params.inertia * \
            as_complex(state.vel_m)
        scale = np.minimum(1.0, params.v_max_m / np.maximum(np.abs(v), 1e-300))
        v *= scale.astype(np.complex128)
        return as_vec(v), as_vec(v + zp)
    vel = (
        params.inertia * state.vel_m
        + params.c1 * r1 * (state.best_pos_m - pos_m)
        + params.c2 * r2 * (state.nbest_pos_m - pos_m)
    )
    speed = np.sqrt(vel[..., 0] ** 2 + vel[..., 1] ** 2)
    scale = np.minimum(1.0, params.v_max_m / np.maximum(speed, 1e-300))
    vel *= scale[..., None]
    return vel, pos_m + vel


def commit(state: SwarmState, vel_m: np.ndarray, moved: np.ndarray) -> SwarmState:
    """Keep the new velocity where the agent moved; agents that held keep their old one."""
    return replace(state, vel_m=where_vec(moved, vel_m, state.vel_m))
