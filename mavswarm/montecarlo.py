"""The offline engine: Monte-Carlo runs of a mission, vectorised over (runs, agents).

Positions come from ideal kinematics (an agent reaches its target each round) and readings
from the world's sensor model; the decision side is the core's `swarm_round`, the same one
the live twin server calls (compiled with numba: the first call on a machine compiles and
caches the kernels, see README).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mavswarm.alloc import tune_allocator
from mavswarm.core import fused
from mavswarm.core.metrics import first_reach
from mavswarm.core.observe import observe
from mavswarm.core.pso import init_swarm
from mavswarm.core.rng import BatchRng
from mavswarm.core.schemes import BaseStation, DeviceToDevice, DigitalTwin, make_scheme
from mavswarm.core.step import swarm_round
from mavswarm.core.world import initial_positions
from mavswarm.mission import Mission

_BUILT_IN = {"dt": DigitalTwin, "bs": BaseStation, "d2d": DeviceToDevice}  # what fused runs


@dataclass(frozen=True)
class SimResult:
    """Curves are (T+1, R): index 0 is the start, index t after round t."""

    seed: int
    run_ids: tuple[int, ...]
    mean_m: np.ndarray
    median_m: np.ndarray
    within: np.ndarray
    tx: np.ndarray
    rounds_to_target: np.ndarray
    tx_to_target: np.ndarray
    final_pos_m: np.ndarray
    budget_stopped: np.ndarray | None = None  # (R,) True where budget_total ended the run
    trajectories_m: np.ndarray | None = None  # (T+1, K, N, 2) float32: the first K runs
    last_round: np.ndarray | None = None  # (R,) the last round each run executed

    @property
    def cum_tx(self) -> np.ndarray:
        """Cumulative transmissions (T+1, R)."""
        return np.cumsum(self.tx, axis=0)

    @property
    def final_mean_m(self) -> np.ndarray:
        """Per run (R,): mean true distance after the last round."""
        return self.mean_m[-1]

    @property
    def final_within(self) -> np.ndarray:
        """Per run (R,): fraction of agents within the arrival radius after the last round."""
        return self.within[-1]

    @property
    def total_tx(self) -> np.ndarray:
        """Per run (R,): transmissions spent over the whole run."""
        return self.tx.sum(axis=0)


def simulate(
    mission: Mission,
    runs: int | None = None,
    seed: int | None = None,
    run_offset: int = 0,
    on_round: Callable[[int], None] | None = None,
    on_positions: Callable[[int, np.ndarray], None] | None = None,
    keep_trajectories: int = 0,
    per_round: bool = False,
) -> SimResult:
    """Run `runs` Monte-Carlo runs (indices run_offset...) of `mission` with `seed`.

    `on_round(t)` is called after each round; `on_positions(t, pos)` with every run's
    positions (R,N,2) at the start (t = 0) and after each round (read-only; copy to keep).
    `budget_stopped` (R,) in the result marks runs the total budget stopped early.
    `keep_trajectories` K: also keep every position of the first K runs (memory
    (T+1) * K * N * 2 float32, independent of the number of runs).

    The built-in schemes without a per-round budget run many rounds per compiled call
    (`core.fused`; `on_round` is then called in bursts, once per round); `per_round` (or
    `on_positions`, or a plug-in scheme) makes every round a `swarm_round` call. Both give
    identical results.
    """
    tune_allocator()
    runs = mission.runs if runs is None else runs
    seed = mission.seed if seed is None else seed
    ids = tuple(range(run_offset, run_offset + runs))
    rng = BatchRng(seed, ids)
    N, T = mission.agents.count, mission.rounds
    spill, sigma, radius = mission.spill_m, mission.sensor.sigma_m, mission.metrics.arrival_radius_m
    pos = initial_positions(N, mission.size_m, rng)
    d_hat, metrics = observe(pos, spill, sigma, _noise(rng, sigma, N), radius)
    state = init_swarm(pos, d_hat)
    present = np.ones((runs, N), dtype=bool)
    curves = {k: np.zeros((T + 1, runs)) for k in ("mean_m", "median_m", "within")}
    tx = np.zeros((T + 1, runs), dtype=np.int64)
    spent = np.zeros(runs, dtype=np.int64)
    active = np.ones(runs, dtype=bool)
    stopped = np.zeros(runs, dtype=bool)
    _record(curves, 0, metrics)
    if on_positions is not None:
        on_positions(0, pos)
    keep = min(max(keep_trajectories, 0), runs)
    traj = np.full((T + 1, keep, N, 2), np.nan, dtype=np.float32) if keep else None
    last_round = np.full(runs, T, dtype=np.int64)
    if traj is not None:
        traj[0] = pos[:keep]
    compiled = not per_round and on_positions is None and compiled_rounds(mission)
    if compiled:
        pos = _fused_rounds(mission, rng, pos, d_hat, state, curves, tx, spent, active,
                            stopped, last_round, traj, on_round)
    for t in range(1, T + 1) if not compiled else ():
        if mission.metrics.stop_at_fraction:
            active &= curves["within"][t - 1] < mission.metrics.fraction
        out = swarm_round(state, pos, d_hat, present, mission.scheme, mission.pso, rng, spent,
                          active=active)
        state, pos = out.state, out.target_m
        stopped |= active & ~out.executed
        active &= out.executed
        last_round = np.where(~active & (last_round == T), t - 1, last_round)
        if traj is not None:
            traj[t] = pos[:keep]
        d_hat, metrics = observe(pos, spill, sigma, _noise(rng, sigma, N), radius)
        tx[t] = out.tx
        spent += out.tx
        _record(curves, t, metrics)
        if on_positions is not None:
            on_positions(t, pos)
        if on_round is not None:
            on_round(t)
    reach = first_reach(curves["within"], mission.metrics.fraction)
    cum = np.cumsum(tx, axis=0)
    tx_reach = np.where(reach >= 0, cum[np.maximum(reach, 0), np.arange(runs)], -1)
    return SimResult(seed, ids, curves["mean_m"], curves["median_m"], curves["within"], tx,
                     reach, tx_reach, pos, stopped, traj, last_round)


def compiled_rounds(mission: Mission) -> bool:
    """True if `simulate` runs this mission's rounds in the compiled loop (`core.fused`,
    which releases the GIL): a built-in scheme without a per-round budget."""
    return fused.supports(mission.scheme.kind, mission.scheme.budget_per_round) and \
        type(make_scheme(mission.scheme)) is _BUILT_IN.get(mission.scheme.kind)


def _fused_rounds(mission: Mission, rng: BatchRng, pos: np.ndarray, d_hat: np.ndarray,
                  state, curves: dict, tx: np.ndarray, spent: np.ndarray, active: np.ndarray,
                  stopped: np.ndarray, last_round: np.ndarray, traj: np.ndarray | None,
                  on_round: Callable[[int], None] | None) -> np.ndarray:
    """All T rounds by `core.fused.run_rounds`, block by block, in place; returns positions."""
    sch, ch, p = mission.scheme, mission.scheme.channel, mission.pso
    R, N = d_hat.shape
    T = mission.rounds
    kind = fused.KINDS[sch.kind]
    k, picking, lossy, u_width = 0, False, not ch.lossless, 0
    if sch.kind == "bs":
        k = max(N - 1 if sch.k is None else min(sch.k, N - 1), 0)
        picking, lossy = 0 < k < N - 1, lossy and k > 0
        u_width = k
    elif sch.kind == "dt":
        u_width = 2
    pso_method = "standard_normal" if p.random == "normal" else "random"
    pso_cols = 4 if p.random == "uniform2" else 2
    sigma = mission.sensor.sigma_m
    chan_keys = rng.pair_keys("channel") if lossy and kind == 2 else np.zeros(R, np.uint64)
    state_arrays = tuple(np.ascontiguousarray(a, dtype=np.float64) for a in (
        pos, d_hat, state.vel_m, state.best_d_m, state.best_pos_m, state.nbest_d_m,
        state.nbest_pos_m, state.report_d_m, state.report_pos_m))
    books = (spent, active, stopped, last_round)
    out_curves = (curves["mean_m"], curves["median_m"], curves["within"], tx)
    traj_arr = traj if traj is not None else np.zeros((1, 0, N, 2), np.float32)
    m = mission.metrics
    world = (float(mission.spill_m[0]), float(mission.spill_m[1]), float(sigma),
             float(m.arrival_radius_m))
    scheme = (int(k), bool(picking), float(sch.radius_m), float(ch.loss), ch.edge_loss_or_nan,
              bool(lossy), ch.leg_keeps(), float((1.0 - ch.loss) ** 4), chan_keys)
    pso = (float(p.c1), float(p.c2), float(p.inertia), float(p.v_max_m))
    stop = (bool(m.stop_at_fraction), float(m.fraction),
            -1 if sch.budget_total is None else int(sch.budget_total))
    none = (np.zeros(R, np.uint64), 0)  # a stream the kernel does not read
    t = 1
    while t <= T:
        b = min(fused.MAX_BLOCK, T - t + 1)
        # the streams the per-round path would draw, in its shapes, b calls each
        draws = (*rng.claim("pso", pso_method, (N, pso_cols), b),
                 *(rng.claim("sensor", "standard_normal", (N,), b) if sigma != 0 else none),
                 *(rng.claim("scheme", "random", (N, k), b) if picking else none),
                 *(rng.claim("channel", "random", (N, u_width), b)
                   if lossy and kind != 2 else none),
                 p.random == "normal", pso_cols, u_width)
        fused.run_rounds(kind, t, b, T, world, state_arrays, draws, scheme, pso, stop, books,
                         out_curves, traj_arr)
        if on_round is not None:
            for tt in range(t, t + b):
                on_round(tt)
        t += b
    return state_arrays[0]


def _noise(rng: BatchRng, sigma: float, agents: int) -> np.ndarray | None:
    """Unit sensor noise (R,N) float32 for one round (the world's `add_noise` draws)."""
    return rng.normal32("sensor", (agents,)) if sigma != 0 else None


def _record(curves: dict[str, np.ndarray], t: int, m: dict[str, np.ndarray]) -> None:
    for k, v in m.items():
        curves[k][t] = v
