"""Algorithm 1 of the paper (modified PSO) on batched arrays, compiled with numba.

Shapes: R runs, N agents. Positions `(R, N, 2)` in metres, readings `(R, N)` in metres.
The functions see only what an agent may know (its position, its reading and the readings
it heard); the true spill position never enters here, only `metrics` reads it.

A round's PSO part is `update`: fold in the new reading and what was heard (lines 8-15),
velocity update eq. (1) with the |v| <= v_max rescaling, target eq. (2), and keep the new
velocity only for agents that really move. `draw_coefficients` makes its r1, r2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit, prange

from mavswarm.core.par import use_parallel
from mavswarm.core.rng import BatchRng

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
    t: int = 0
    scheme_memory: object = field(default=None, compare=False)

    @property
    def shape(self) -> tuple[int, int]:
        """(runs, agents)."""
        return self.best_d_m.shape


def init_swarm(pos_m: np.ndarray, d_hat_m: np.ndarray) -> SwarmState:
    """Algorithm 1 lines 2-5: bests start at each agent's first reading; v0 = 0."""
    pos = np.ascontiguousarray(pos_m, dtype=float)
    d = np.ascontiguousarray(d_hat_m, dtype=float)
    return SwarmState(
        vel_m=np.zeros_like(pos),
        best_d_m=d.copy(),
        best_pos_m=pos.copy(),
        nbest_d_m=d.copy(),
        nbest_pos_m=pos.copy(),
        report_d_m=d.copy(),
        report_pos_m=pos.copy(),
    )


def draw_coefficients(params: PsoParams, rng: BatchRng, agents: int) -> np.ndarray:
    """r1, r2 for one round, float32: (R,N,2) scalars per agent [r1, r2], or (R,N,4) for
    `uniform2` [r1x, r1y, r2x, r2y]."""
    if params.random == "uniform":
        return rng.random32("pso", (agents, 2))
    if params.random == "uniform2":
        return rng.random32("pso", (agents, 4))
    return rng.normal32("pso", (agents, 2))


def update(state: SwarmState, pos_m: np.ndarray, d_hat_m: np.ndarray, fresh: np.ndarray,
           heard_d_m: np.ndarray, heard_pos_m: np.ndarray, move: np.ndarray,
           executed: np.ndarray, r: np.ndarray, params: PsoParams,
           bounds_m: tuple[float, float] | None) -> tuple[SwarmState, np.ndarray]:
    """One round of Algorithm 1's PSO for runs that `executed` (R,); returns (state, target).

    fresh (R,N): agents whose reading reached the decision side (their reports and own bests
    take it); heard_d_m/heard_pos_m: best reading heard (+inf if none) and where; move: who
    gets a new target (the others hold: target = position, velocity kept); r from
    `draw_coefficients`; bounds_m = (width, height) clamps targets to the map.
    """
    width, height = (np.inf, np.inf) if bounds_m is None else (float(bounds_m[0]),
                                                             float(bounds_m[1]))
    kernel = _update_parallel if use_parallel(*d_hat_m.shape) else _update_serial
    out = kernel(pos_m, d_hat_m, state.vel_m, state.best_d_m, state.best_pos_m,
                  state.nbest_d_m, state.nbest_pos_m, state.report_d_m, state.report_pos_m,
                  fresh, heard_d_m, heard_pos_m, move, executed, r, params.c1, params.c2,
                  params.inertia, params.v_max_m, bounds_m is not None,
                  width, height)
    vel, best_d, best_pos, nbest_d, nbest_pos, rep_d, rep_pos, target = out
    return SwarmState(vel, best_d, best_pos, nbest_d, nbest_pos, rep_d, rep_pos,
                      state.t, state.scheme_memory), target


@njit(cache=True)
def _update_serial(pos, d_hat, vel, best_d, best_pos, nbest_d, nbest_pos, rep_d, rep_pos, fresh,
            heard_d, heard_pos, move, executed, r, c1, c2, w, vmax, clamp, width, height):
    o_vel, o_best_pos, o_nbest_pos = np.empty_like(vel), np.empty_like(best_pos), \
        np.empty_like(nbest_pos)
    o_rep_pos, target = np.empty_like(rep_pos), np.empty_like(pos)
    o_best_d, o_nbest_d, o_rep_d = np.empty_like(best_d), np.empty_like(nbest_d), \
        np.empty_like(rep_d)
    for ri in range(d_hat.shape[0]):
        _update_run(pos[ri], d_hat[ri], vel[ri], best_d[ri], best_pos[ri], nbest_d[ri],
                    nbest_pos[ri], rep_d[ri], rep_pos[ri], fresh[ri], heard_d[ri],
                    heard_pos[ri], move[ri], executed[ri], r[ri], c1, c2, w, vmax, clamp,
                    width, height, o_vel[ri], o_best_d[ri], o_best_pos[ri],
                    o_nbest_d[ri], o_nbest_pos[ri], o_rep_d[ri], o_rep_pos[ri], target[ri])
    return o_vel, o_best_d, o_best_pos, o_nbest_d, o_nbest_pos, o_rep_d, o_rep_pos, target


@njit(parallel=True, cache=True)
def _update_parallel(pos, d_hat, vel, best_d, best_pos, nbest_d, nbest_pos, rep_d, rep_pos, fresh,
            heard_d, heard_pos, move, executed, r, c1, c2, w, vmax, clamp, width, height):
    o_vel, o_best_pos, o_nbest_pos = np.empty_like(vel), np.empty_like(best_pos), \
        np.empty_like(nbest_pos)
    o_rep_pos, target = np.empty_like(rep_pos), np.empty_like(pos)
    o_best_d, o_nbest_d, o_rep_d = np.empty_like(best_d), np.empty_like(nbest_d), \
        np.empty_like(rep_d)
    for ri in prange(d_hat.shape[0]):
        _update_run(pos[ri], d_hat[ri], vel[ri], best_d[ri], best_pos[ri], nbest_d[ri],
                    nbest_pos[ri], rep_d[ri], rep_pos[ri], fresh[ri], heard_d[ri],
                    heard_pos[ri], move[ri], executed[ri], r[ri], c1, c2, w, vmax, clamp,
                    width, height, o_vel[ri], o_best_d[ri], o_best_pos[ri],
                    o_nbest_d[ri], o_nbest_pos[ri], o_rep_d[ri], o_rep_pos[ri], target[ri])
    return o_vel, o_best_d, o_best_pos, o_nbest_d, o_nbest_pos, o_rep_d, o_rep_pos, target


@njit(cache=True)
def _update_run(pos, d_hat, vel, best_d, best_pos, nbest_d, nbest_pos, rep_d, rep_pos, fresh,
                heard_d, heard_pos, move, on, r, c1, c2, w, vmax, clamp, width, height, o_vel,
                o_best_d, o_best_pos, o_nbest_d, o_nbest_pos, o_rep_d, o_rep_pos, target):
    """One run of `update` (its arrays without the runs axis). r is (N,2) [r1, r2] or (N,4)
    [r1x, r1y, r2x, r2y]. Each agent's outputs are written after all its inputs are read,
    so the outputs may be the inputs themselves (the offline loop updates in place)."""
    if not on:  # the run did not execute: everything holds
        o_vel[:], o_best_d[:], o_best_pos[:] = vel, best_d, best_pos
        o_nbest_d[:], o_nbest_pos[:], o_rep_d[:], o_rep_pos[:] = nbest_d, nbest_pos, rep_d, \
            rep_pos
        target[:] = pos
        return
    a = r.shape[1] // 4  # 1 for per-axis weights, 0 for one scalar per agent
    c1y, c2x, c2y = a, 1 + a, 1 + 2 * a
    for i in range(d_hat.size):
        # Algorithm 1 lines 8-15: reports, own best, neighbourhood best (only ever improve)
        px, py, d = pos[i, 0], pos[i, 1], d_hat[i]
        f = fresh[i]
        rd, rx, ry = rep_d[i], rep_pos[i, 0], rep_pos[i, 1]
        o_rep_d[i] = d if f else rd
        o_rep_pos[i, 0] = px if f else rx
        o_rep_pos[i, 1] = py if f else ry
        bd, bx, by = best_d[i], best_pos[i, 0], best_pos[i, 1]
        own = f & (d < bd)  # selects, not branches: these are coin flips once converged
        bd = d if own else bd
        bx = px if own else bx
        by = py if own else by
        o_best_d[i], o_best_pos[i, 0], o_best_pos[i, 1] = bd, bx, by
        gd, gx, gy = nbest_d[i], nbest_pos[i, 0], nbest_pos[i, 1]
        hd = heard_d[i]
        heard = hd < gd
        gd = hd if heard else gd
        gx = heard_pos[i, 0] if heard else gx
        gy = heard_pos[i, 1] if heard else gy
        o_nbest_d[i], o_nbest_pos[i, 0], o_nbest_pos[i, 1] = gd, gx, gy
        # eq. (1), |v| <= v_max by rescaling, eq. (2); agents that do not move hold
        vx0, vy0 = vel[i, 0], vel[i, 1]
        vx = w * vx0 + (c1 * r[i, 0]) * (bx - px) + (c2 * r[i, c2x]) * (gx - px)
        vy = w * vy0 + (c1 * r[i, c1y]) * (by - py) + (c2 * r[i, c2y]) * (gy - py)
        speed = math.sqrt(vx * vx + vy * vy)  # not hypot (10x slower); metres never overflow
        if speed > vmax:
            vx, vy = vx * vmax / speed, vy * vmax / speed
        m = move[i]
        tx, ty = (px + vx, py + vy) if m else (px, py)
        if clamp and m:  # targets on the map; the velocity is what the agent really flies
            tx, ty = min(max(tx, 0.0), width), min(max(ty, 0.0), height)
            vx, vy = tx - px, ty - py
        o_vel[i, 0] = vx if m else vx0
        o_vel[i, 1] = vy if m else vy0
        target[i, 0], target[i, 1] = tx, ty
