"""The offline engine's compiled multi-round loop: many rounds of every run per call.

`swarm_round` runs one round per Python call (the live twin server needs exactly that). The
offline engine, for the built-in schemes without a per-round budget, instead hands a block of
rounds to `run_rounds`, which loops inside numba over runs (prange when it pays) and rounds,
calling the very same per-run kernels the round is made of (`dt._dt_run`, `bs._bs_run`,
`d2d._tree_run`, `pso._update_run`, `observe._observe_run`): the same Algorithm 1, without a
Python call, an allocation or a numpy pass per round. The draws are the same too: they are
counter-based (`core.rng`), so the kernel computes each round's draws itself, with the
functions `BatchRng` uses, from the keys and call numbers `BatchRng.claim` reserves: both
paths give identical results (tested).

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
from mavswarm.core.rng import fill_normal32, fill_uniform32

KINDS = {"dt": 0, "bs": 1, "d2d": 2}
MAX_BLOCK = 64  # rounds per compiled call (on_round is called once per block)


def supports(scheme_kind: str, budget_per_round: int | None) -> bool:
    """True if the compiled loop covers this scheme (built-in, no per-round budget)."""
    return scheme_kind in KINDS and budget_per_round is None


def run_rounds(kind: int, t0: int, rounds: int, T: int, world: tuple, state: tuple,
               draws: tuple, scheme: tuple, pso: tuple, stop: tuple, books: tuple,
               curves: tuple, traj: np.ndarray) -> None:
    """Rounds t0 .. t0 + rounds - 1 of every run, in place.

    world (sx, sy, sigma, arrival radius); state (pos, d_hat, vel, best_d, best_pos, nbest_d,
    nbest_pos, rep_d, rep_pos), runs first; draws: (keys (R,) uint64, first call number) of
    the pso, sensor, scheme (BS picks) and channel (DT/BS legs) streams as `BatchRng.claim`
    gives them, then (pso normal?, pso columns 2|4, channel columns); scheme (k, picking,
    radius, loss, edge_loss, lossy, keeps, bs_keep, chan_keys); pso (c1, c2, inertia, v_max);
    stop (stop_at_fraction, fraction, budget_total or -1); books (spent, active, stopped,
    last_round) (R,); curves (mean, median, within, tx) (T+1, R); traj (T+1, K, N, 2)
    float32 for the first K runs.
    """
    R, N = state[1].shape
    par = use_parallel(R, N * rounds, 2.0 if kind == 2 else 1.0)
    kernel = _rounds_parallel if par else _rounds_serial
    kernel(kind, t0, rounds, T, *world, *state, *draws, *scheme, *pso, *stop, *books, *curves,
           traj)


@njit(cache=True, nogil=True)  # sweeps run units on worker threads
def _rounds_serial(
        kind, t0, B, T, sx, sy, sigma, arrival, pos, d_hat, vel, best_d, best_pos, nbest_d,
        nbest_pos, rep_d, rep_pos, pso_keys, pso_c0, sensor_keys, sensor_c0, scheme_keys,
        scheme_c0, chan_u_keys, chan_c0, pso_normal, pso_cols, u_width, k, picking, radius,
        loss, edge_loss, lossy, keeps, bs_keep, chan_keys, c1, c2, w, vmax, stop_frac,
        fraction, budget_total, spent, active, stopped, last_round, mean_c, median_c,
        within_c, tx_c, traj):
    for r in range(pos.shape[0]):
        _run_block(r, kind, t0, B, T, sx, sy, sigma, arrival, pos[r], d_hat[r], vel[r],
                   best_d[r], best_pos[r], nbest_d[r], nbest_pos[r], rep_d[r], rep_pos[r],
                   pso_keys, pso_c0, sensor_keys, sensor_c0, scheme_keys, scheme_c0,
                   chan_u_keys, chan_c0, pso_normal, pso_cols, u_width, k, picking, radius,
                   loss, edge_loss, lossy, keeps, bs_keep, chan_keys, c1, c2, w, vmax,
                   stop_frac, fraction, budget_total, spent, active, stopped, last_round,
                   mean_c, median_c, within_c, tx_c, traj)


@njit(parallel=True, cache=True, nogil=True)
def _rounds_parallel(
        kind, t0, B, T, sx, sy, sigma, arrival, pos, d_hat, vel, best_d, best_pos, nbest_d,
        nbest_pos, rep_d, rep_pos, pso_keys, pso_c0, sensor_keys, sensor_c0, scheme_keys,
        scheme_c0, chan_u_keys, chan_c0, pso_normal, pso_cols, u_width, k, picking, radius,
        loss, edge_loss, lossy, keeps, bs_keep, chan_keys, c1, c2, w, vmax, stop_frac,
        fraction, budget_total, spent, active, stopped, last_round, mean_c, median_c,
        within_c, tx_c, traj):
    for r in prange(pos.shape[0]):
        _run_block(r, kind, t0, B, T, sx, sy, sigma, arrival, pos[r], d_hat[r], vel[r],
                   best_d[r], best_pos[r], nbest_d[r], nbest_pos[r], rep_d[r], rep_pos[r],
                   pso_keys, pso_c0, sensor_keys, sensor_c0, scheme_keys, scheme_c0,
                   chan_u_keys, chan_c0, pso_normal, pso_cols, u_width, k, picking, radius,
                   loss, edge_loss, lossy, keeps, bs_keep, chan_keys, c1, c2, w, vmax,
                   stop_frac, fraction, budget_total, spent, active, stopped, last_round,
                   mean_c, median_c, within_c, tx_c, traj)


@njit(cache=True)
def _run_block(
        r, kind, t0, B, T, sx, sy, sigma, arrival, pos, d_hat, vel, best_d, best_pos, nbest_d,
        nbest_pos, rep_d, rep_pos, pso_keys, pso_c0, sensor_keys, sensor_c0, scheme_keys,
        scheme_c0, chan_u_keys, chan_c0, pso_normal, pso_cols, u_width, k, picking, radius,
        loss, edge_loss, lossy, keeps, bs_keep, chan_keys, c1, c2, w, vmax, stop_frac,
        fraction, budget_total, spent, active, stopped, last_round, mean_c, median_c,
        within_c, tx_c, traj):
    """Run r's rounds of the block; its state arrays (no runs axis) are updated in place."""
    N = d_hat.size
    present = np.ones(N, dtype=np.bool_)
    heard_d, heard_pos = np.empty(N), np.empty((N, 2))
    fresh, move = np.ones(N, dtype=np.bool_), np.ones(N, dtype=np.bool_)
    pr = np.empty((N, pso_cols), dtype=np.float32)
    noise = np.zeros(N, dtype=np.float32)
    u_pick = np.empty((N, max(k, 1)), dtype=np.float32)
    u_chan = np.empty((N, max(u_width, 1)), dtype=np.float32)
    dist = np.empty(N)
    no_order = np.empty(0, dtype=np.int64)
    keep_traj = r < traj.shape[1]
    for b in range(B):
        t = t0 + b
        if active[r] and stop_frac and not within_c[t - 1, r] < fraction:
            active[r] = False
        if active[r]:
            if lossy and kind != 2:
                fill_uniform32(chan_u_keys[r], chan_c0 + b, u_chan.reshape(-1))
            if kind == 0:
                txr = _dt_run(pos, d_hat, rep_d, rep_pos, present, u_chan, lossy, keeps,
                              heard_d, heard_pos, fresh, move)
            else:
                heard_d[:] = np.inf
                heard_pos[:] = pos
                if kind == 1:
                    if picking:
                        fill_uniform32(scheme_keys[r], scheme_c0 + b, u_pick.reshape(-1))
                    txr = _bs_run(pos, d_hat, present, present, k, u_pick, u_chan, lossy,
                                  bs_keep, heard_d, heard_pos)
                else:
                    order = np.argsort(d_hat, kind="mergesort") if lossy else no_order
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
        if pso_normal:
            fill_normal32(pso_keys[r], pso_c0 + b, pr.reshape(-1))
        else:
            fill_uniform32(pso_keys[r], pso_c0 + b, pr.reshape(-1))
        _update_run(pos, d_hat, vel, best_d, best_pos, nbest_d, nbest_pos, rep_d, rep_pos,
                    fresh, heard_d, heard_pos, move, True, pr, c1, c2, w, vmax, False,
                    np.inf, np.inf, vel, best_d, best_pos, nbest_d, nbest_pos, rep_d, rep_pos,
                    pos)  # in place: every output element is written after its inputs are read
        spent[r] += txr
        tx_c[t, r] = txr
        if sigma != 0:
            fill_normal32(sensor_keys[r], sensor_c0 + b, noise)
        mean_c[t, r], median_c[t, r], within_c[t, r] = _observe_run(
            pos, sx, sy, sigma, noise, arrival, d_hat, dist)
        if keep_traj:
            for i in range(N):
                traj[t, r, i, 0], traj[t, r, i, 1] = pos[i, 0], pos[i, 1]
