"""Algorithm 1 written straight from the paper, one agent at a time (tests and bench only).

`RecordingRng` records the engine's draws so this loop can replay exactly the same ones.
"""

import math
from collections import defaultdict, deque

import numpy as np

from mavswarm.core.rng import BatchRng
from mavswarm.mission import Mission


class RecordingRng(BatchRng):
    """A BatchRng that remembers every fixed-shape draw, per stream, in order."""

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.log = defaultdict(deque)

    def _draw(self, stream, method, shape):
        out = super()._draw(stream, method, shape)
        self.log[stream].append(out[0].astype(np.float64))
        return out


def reference(mission: Mission, log, rounds: int):
    """Algorithm 1, one agent at a time, Python floats; draws replayed from `log`."""
    n, c1, c2, vmax = mission.agents.count, mission.pso.c1, mission.pso.c2, mission.pso.v_max_m
    sx, sy = mission.spill_m
    sigma, cfg = mission.sensor.sigma_m, mission.scheme
    init = log["init"].popleft()
    p = [[init[i, 0] * 640.0, init[i, 1] * 600.0] for i in range(n)]

    def reading(i, e):
        return math.hypot(p[i][0] - sx, p[i][1] - sy) + sigma * e

    noise = log["sensor"].popleft()
    d = [reading(i, noise[i]) for i in range(n)]
    v = [[0.0, 0.0] for _ in range(n)]
    dbest, pbest = d[:], [q[:] for q in p]
    g, pg = d[:], [q[:] for q in p]
    history = []
    for _ in range(rounds):
        if cfg.kind == "bs":
            u = log["scheme"].popleft()
        new_p = []
        for i in range(n):
            if cfg.kind == "dt":
                neigh = range(n)
            elif cfg.kind == "d2d":
                neigh = [j for j in range(n) if j != i and
                         math.hypot(p[i][0] - p[j][0], p[i][1] - p[j][1]) <= cfg.radius_m]
            else:
                neigh = _sample_without_replacement(u[i], n - 1, i)
            for j in neigh:
                if d[j] < g[i]:
                    g[i], pg[i] = d[j], p[j][:]
            if d[i] < dbest[i]:
                dbest[i], pbest[i] = d[i], p[i][:]
            new_p.append(None)
        r = log["pso"].popleft()
        for i in range(n):
            r1, r2 = r[i, 0], r[i, 1]
            vi = [v[i][a] + c1 * r1 * (pbest[i][a] - p[i][a]) + c2 * r2 * (pg[i][a] - p[i][a])
                  for a in range(2)]
            speed = math.hypot(*vi)
            if speed > vmax:
                vi = [x * vmax / speed for x in vi]
            v[i] = vi
            new_p[i] = [p[i][0] + vi[0], p[i][1] + vi[1]]
        p = new_p
        noise = log["sensor"].popleft()
        d = [reading(i, noise[i]) for i in range(n)]
        history.append([q[:] for q in p])
    return np.array(history)


def _sample_without_replacement(u, pool, own):
    """Floyd's algorithm over the pool of the other agents, one uniform per step."""
    others = [j for j in range(pool + 1) if j != own]
    chosen = set()
    for i, x in enumerate(u):
        j = pool - len(u) + i
        t = min(int(x * (j + 1)), j)
        chosen.add(j if t in chosen else t)
    return [others[m] for m in chosen]


def record_run(mission: Mission, seed: int) -> tuple[np.ndarray, dict]:
    """Simulate one run, returning its targets per round (T, N, 2) and its draw log."""
    import mavswarm.montecarlo as mc

    rec: dict = {}
    positions = []
    real_rng, real_round = mc.BatchRng, mc.swarm_round

    def make(seed_, runs):
        rec["rng"] = RecordingRng(seed_, runs)
        return rec["rng"]

    def spy(*a, **k):
        out = real_round(*a, **k)
        positions.append(out.target_m[0].copy())
        return out

    mc.BatchRng, mc.swarm_round = make, spy
    try:
        mc.simulate(mission, runs=1, seed=seed)
    finally:
        mc.BatchRng, mc.swarm_round = real_rng, real_round
    return np.array(positions), rec["rng"].log
