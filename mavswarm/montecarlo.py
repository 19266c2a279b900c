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
from mavswarm.core.metrics import first_reach
from mavswarm.core.observe import observe
from mavswarm.core.pso import init_swarm
from mavswarm.core.rng import BatchRng
from mavswarm.core.step import swarm_round
from mavswarm.core.world import initial_positions
from mavswarm.mission import Mission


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
) -> SimResult:
    """Run `runs` Monte-Carlo runs (indices run_offset...) of `mission` with `seed`.

    `on_round(t)` is called after each round; `on_positions(t, pos)` with every run's
    positions (R,N,2) at the start (t = 0) and after each round (read-only; copy to keep).
    `budget_stopped` (R,) in the result marks runs the total budget stopped early.
    `keep_trajectories` K: also keep every position of the first K runs (memory
    (T+1) * K * N * 2 float32, independent of the number of runs).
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
    for t in range(1, T + 1):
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


def _noise(rng: BatchRng, sigma: float, agents: int) -> np.ndarray | None:
    """Unit sensor noise (R,N) float32 for one round (the world's `add_noise` draws)."""
    return rng.normal32("sensor", (agents,)) if sigma != 0 else None


def _record(curves: dict[str, np.ndarray], t: int, m: dict[str, np.ndarray]) -> None:
    for k, v in m.items():
        curves[k][t] = v
