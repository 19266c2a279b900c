"""The offline engine's compiled multi-round loop: many rounds of every run per call.

`swarm_round` runs one round per Python call (the live twin server needs exactly that). The
offline engine, for the built-in schemes without a per-round budget, instead hands a block of
rounds to `run_rounds`, which loops inside numba over runs (prange when it pays) and rounds,
calling the very same per-run kernels the round is made of (`dt._dt_run`, `bs._bs_run`,
`d2d._tree_run`, `pso._update_run`, `observe._observe_run`): the same Algorithm 1, without a
Python call, an allocation or a numpy pass per round. The draws are the same too: each
stream's per-run generator fills the block's rounds in the order `swarm_round` would draw
them one round at a time (`BatchRng.block32`), so both paths give identical results (tested).

A run that has stopped (target fraction reached, total budget) holds everything: its later
rounds copy the last metrics and cost 0 without being computed (exactly what the per-round
path computes for a run that does not execute: same positions, same metrics).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from mavswarm.core.bs import _bs_run
from mavswarm.core.d2d import TX_PER_D2D_INQUIRY, _tree_run
from mavswarm.core.dt import _dt_run
from mavswarm.core.observe import _observe_run
from mavswarm.core.par import use_parallel
from mavswarm.core.pso import _update_run

KINDS = {"dt": 0, "bs": 1, "d2d": 2}
_DRAW_FLOATS = 1 << 22  # draws held per block, all runs: bounds memory at 16 MiB
MAX_BLOCK = 64


def supports(scheme_kind: str, budget_per_round: int | None) -> bool:
    """True if the compiled loop covers this scheme (built-in, no per-round budget)."""
    return scheme_kind in KINDS and budget_per_round is None


def block_rounds(runs: int, agents: int, floats_per_agent: int) -> int:
    """Rounds per block so the block's draws stay within _DRAW_FLOATS."""
    return int(max(1, min(MAX_BLOCK, _DRAW_FLOATS // max(runs * agents * floats_per_agent, 1))))


def run_rounds(kind: int, t0: int, rounds: int, T: int, world: tuple, state: tuple,
               draws: tuple, scheme: tuple, pso: tuple, stop: tuple, books: tuple,
               curves: tuple, traj: np.ndarray) -> None:
    """Rounds t0 .. t0 + rounds - 1 of every run, in place.

    world (sx, sy, sigma, arrival radius); state (pos, d_hat, vel, best_d, best_pos, nbest_d,
    nbest_pos, rep_d, rep_pos), runs first; draws (pso (R,B,N,2|4), noise (R,B,N),
    u_pick (R,B,N,kd), u_chan (R,B,N,w)); scheme (k, picking, radius, loss, edge_loss, lossy, keeps,
    bs_keep, chan_keys); pso (c1, c2, inertia, v_max); stop (stop_at_fraction, fraction,
    budget_total or -1); books (spent, active, stopped, last_round) (R,); curves (mean,
    median, within, tx) (T+1, R); traj (T+1, K, N, 2) float32 for the first K runs.
    """
    R, N = state[1].shape
    par = use_parallel(R, N * rounds, 2.0 if kind == 2 else 1.0)
    kernel = _rounds_parallel if par else _rounds_serial
    kernel(kind, t0, rounds, T, *world, *state, *draws, *scheme, *pso, *stop, *books, *curves,
           traj)


@njit(cache=True)
def _rounds_serial(kind, t0, B, T, sx, sy, sigma, arrival, pos, d_hat, vel, best_d, best_pos,
                   nbest_d, nbest_pos, rep_d, rep_pos, pso_r, noise, u_pick, u_chan, k, picking,
                   radius, loss, edge_loss, lossy, keeps, bs_keep, chan_keys, c1, c2, w, vmax,
                   stop_frac, fraction, budget_total, spent, active, stopped, last_round,
                   mean_c, median_c, within_c, tx_c, traj):
    for r in range(pos.shape[0]):
        _run_block(r, kind, t0, B, T, sx, sy, sigma, arrival, pos[r], d_hat[r], vel[r],
                   best_d[r], best_pos[r], nbest_d[r], nbest_pos[r], rep_d[r], rep_pos[r],
                   pso_r, noise, u_pick, u_chan, k, picking, radius, loss, edge_loss, lossy, keeps,
                   bs_keep, chan_keys, c1, c2, w, vmax, stop_frac, fraction, budget_total,
                   spent, active, stopped, last_round, mean_c, median_c, within_c, tx_c, traj)


@njit(parallel=True, cache=True)
def _rounds_parallel(kind, t0, B, T, sx, sy, sigma, arrival, pos, d_hat, vel, best_d, best_pos,
                     nbest_d, nbest_pos, rep_d, rep_pos, pso_r, noise, u_pick, u_chan, k, picking,
                     radius, loss, edge_loss, lossy, keeps, bs_keep, chan_keys, c1, c2, w, vmax,
                     stop_frac, fraction, budget_total, spent, active, stopped, last_round,
                     mean_c, median_c, within_c, tx_c, traj):
    for r in prange(pos.shape[0]):
        _run_block(r, kind, t0, B, T, sx, sy, sigma, arrival, pos[r], d_hat[r], vel[r],
                   best_d[r], best_pos[r], nbest_d[r], nbest_pos[r], rep_d[r], rep_pos[r],
                   pso_r, noise, u_pick, u_chan, k, picking, radius, loss, edge_loss, lossy, keeps,
                   bs_keep, chan_keys, c1, c2, w, vmax, stop_frac, fraction, budget_total,
                   spent, active, stopped, last_round, mean_c, median_c, within_c, tx_c, traj)


@njit(cache=True)
def _run_block(r, kind, t0, B, T, sx, sy, sigma, arrival, pos, d_hat, vel, best_d, best_pos,
               nbest_d, nbest_pos, rep_d, rep_pos, pso_r, noise, u_pick, u_chan, k, picking, radius,
               loss, edge_loss, lossy, keeps, bs_keep, chan_keys, c1, c2, w, vmax, stop_frac,
               fraction, budget_total, spent, active, stopped, last_round, mean_c, median_c,
               within_c, tx_c, traj):
    """Run r's rounds of the block; its state arrays (no runs axis) are updated in place."""
    N = d_hat.size
    present = np.ones(N, dtype=np.bool_)
    heard_d, heard_pos = np.empty(N), np.empty((N, 2))
    fresh, move = np.ones(N, dtype=np.bool_), np.ones(N, dtype=np.bool_)
    r4 = np.empty((N, 4), dtype=np.float32)
    zero_noise = np.zeros(N, dtype=np.float32)
    dist = np.empty(N)
    keep_traj = r < traj.shape[1]
    for b in range(B):
        t = t0 + b
        if active[r] and stop_frac and not within_c[t - 1, r] < fraction:
            active[r] = False
        if active[r]:
            if kind == 0:
                txr = _dt_run(pos, d_hat, rep_d, rep_pos, present,
                              u_chan[r, b] if lossy else u_chan[0, 0], lossy, keeps, heard_d,
                              heard_pos, fresh, move)
            else:
                heard_d[:] = np.inf
                heard_pos[:] = pos
                if kind == 1:
                    txr = _bs_run(pos, d_hat, present, present, k,
                                  u_pick[r, b] if picking else u_pick[0, 0],
                                  u_chan[r, b] if lossy else u_chan[0, 0], lossy, bs_keep,
                                  heard_d, heard_pos)
                else:
                    order = np.argsort(d_hat, kind="mergesort")
                    txr = TX_PER_D2D_INQUIRY * _tree_run(
                        pos, d_hat, order, present, radius, loss, edge_loss, lossy,
                        chan_keys[r], t, heard_d, heard_pos)
            if budget_total >= 0 and spent[r] + txr > budget_total:
                active[r] = False
                stopped[r] = True
        if not active[r]:  # holds: same positions, same metrics, nothing spent
            if last_round[r] == T:
                last_round[r] = t - 1
            mean_c[t, r], median_c[t, r], within_c[t, r] = mean_c[t - 1, r], \
                median_c[t - 1, r], within_c[t - 1, r]
            tx_c[t, r] = 0
            if keep_traj:
                traj[t, r] = traj[t - 1, r]
            continue
        pr = pso_r[r, b]
        if pr.shape[1] == 2:  # one scalar per agent: the same weight on both axes
            for i in range(N):
                r4[i, 0] = r4[i, 1] = pr[i, 0]
                r4[i, 2] = r4[i, 3] = pr[i, 1]
        else:
            r4[:] = pr
        _update_run(pos, d_hat, vel, best_d, best_pos, nbest_d, nbest_pos, rep_d, rep_pos,
                    fresh, heard_d, heard_pos, move, True, r4, c1, c2, w, vmax, True, False,
                    np.inf, np.inf, vel, best_d, best_pos, nbest_d, nbest_pos, rep_d, rep_pos,
                    pos)  # in place: every output element is written after its inputs are read
        spent[r] += txr
        tx_c[t, r] = txr
        mean_c[t, r], median_c[t, r], within_c[t, r] = _observe_run(
            pos, sx, sy, sigma, noise[r, b] if sigma != 0 else zero_noise, arrival, d_hat,
            dist)
        if keep_traj:
            for i in range(N):
                traj[t, r, i, 0], traj[t, r, i, 1] = pos[i, 0], pos[i, 1]
