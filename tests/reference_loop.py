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


def reference(mission: Mission, log, rounds: int, pair_key: int | None = None):
    """Algorithm 1, one agent at a time, Python floats; draws replayed from `log`.

    Channel loss (all three schemes): a DT uplink/downlink arrives if its draw
    < 1 - loss^retries (a lost uplink leaves the twin the agent's last report and the agent
    holds, a lost downlink means it holds); a BS inquiry if its draw < (1 - loss)^4; a D2D
    inquiry (i, j) if the pair hash of `pair_key` (the run's channel key) < (1 - p(d))^2.
    """
    n, c1, c2, vmax = mission.agents.count, mission.pso.c1, mission.pso.c2, mission.pso.v_max_m
    sx, sy = mission.spill_m
    sigma, cfg = mission.sensor.sigma_m, mission.scheme
    ch = cfg.channel
    init = log["init"].popleft()
    p = [[init[i, 0] * 640.0, init[i, 1] * 600.0] for i in range(n)]

    def reading(i, e):
        return math.hypot(p[i][0] - sx, p[i][1] - sy) + sigma * e

    noise = log["sensor"].popleft()
    d = [reading(i, noise[i]) for i in range(n)]
    v = [[0.0, 0.0] for _ in range(n)]
    dbest, pbest = d[:], [q[:] for q in p]
    g, pg = d[:], [q[:] for q in p]
    rep, prep = d[:], [q[:] for q in p]  # the DT twins' reports
    k = n - 1 if cfg.k is None else min(cfg.k, n - 1)
    history = []
    for t in range(1, rounds + 1):
        if cfg.kind == "bs" and k < n - 1:
            u = log["scheme"].popleft()
        lossy = not ch.lossless
        uc = log["channel"].popleft() if lossy and cfg.kind != "d2d" else None
        fresh, move = [True] * n, [True] * n
        if cfg.kind == "dt":
            for i in range(n):
                up = uc is None or uc[i, 0] < 1.0 - ch.loss ** ch.retries
                fresh[i] = up
                move[i] = up and (uc is None or uc[i, 1] < 1.0 - ch.loss ** ch.retries)
                if up:
                    rep[i], prep[i] = d[i], p[i][:]
        for i in range(n):
            if cfg.kind == "dt":
                heard = [(rep[j], prep[j]) for j in range(n)]
            elif cfg.kind == "d2d":
                heard = []
                for j in range(n):
                    dist = math.hypot(p[i][0] - p[j][0], p[i][1] - p[j][1])
                    if j != i and dist <= cfg.radius_m and (
                            not lossy or pair_uniform(pair_key, t, i, j)
                            < _d2d_keep(ch, dist, cfg.radius_m)):
                        heard.append((d[j], p[j]))
            else:
                picks = range(n - 1) if k >= n - 1 else \
                    _sample_without_replacement(u[i], n - 1)
                others = [j for j in range(n) if j != i]
                heard = [(d[others[m]], p[others[m]]) for s_, m in enumerate(picks)
                         if uc is None or uc[i, s_] < (1.0 - ch.loss) ** 4]
            for dj, pj in heard:
                if dj < g[i]:
                    g[i], pg[i] = dj, pj[:]
            if fresh[i] and d[i] < dbest[i]:
                dbest[i], pbest[i] = d[i], p[i][:]
        r = log["pso"].popleft()
        new_p = []
        for i in range(n):
            if not move[i]:  # holds: same place, same velocity
                new_p.append(p[i][:])
                continue
            r1, r2 = r[i, 0], r[i, 1]
            vi = [v[i][a] + c1 * r1 * (pbest[i][a] - p[i][a]) + c2 * r2 * (pg[i][a] - p[i][a])
                  for a in range(2)]
            speed = math.hypot(*vi)
            if speed > vmax:
                vi = [x * vmax / speed for x in vi]
            v[i] = vi
            new_p.append([p[i][0] + vi[0], p[i][1] + vi[1]])
        p = new_p
        noise = log["sensor"].popleft()
        d = [reading(i, noise[i]) for i in range(n)]
        history.append([q[:] for q in p])
    return np.array(history)


def _d2d_keep(ch, dist, radius):
    """P(both legs of a D2D inquiry arrive) for a link of length dist."""
    loss = ch.loss
    if ch.d2d_edge_loss is not None:
        loss += (ch.d2d_edge_loss - ch.loss) * min(dist / radius, 1.0) ** 2
    return (1.0 - loss) ** 2


_MASK = (1 << 64) - 1
_GOLDEN, _M1, _M2 = 0x9E3779B97F4A7C15, 0xBF58476D1CE4E5B9, 0x94D049BB133111EB


def _mix(z):
    z = ((z ^ (z >> 30)) * _M1) & _MASK
    z = ((z ^ (z >> 27)) * _M2) & _MASK
    return z ^ (z >> 31)


def pair_uniform(key, t, i, j):
    """The documented per-pair draw (SplitMix64 finaliser chain), in plain Python ints."""
    h = _mix((int(key) + _GOLDEN * (t + 1)) & _MASK)
    h = _mix((h + _GOLDEN * (i + 1)) & _MASK)
    h = _mix((h + _GOLDEN * (j + 1)) & _MASK)
    return (h >> 11) * 2.0 ** -53


def _sample_without_replacement(u, pool):
    """Floyd's algorithm over the pool of the other agents, one uniform per step: the picks
    (indices into the others) in the order drawn."""
    chosen = []
    for i, x in enumerate(u):
        j = pool - len(u) + i
        t = min(int(x * (j + 1)), j)
        chosen.append(j if t in chosen else t)
    return chosen


def record_run(mission: Mission, seed: int) -> tuple[np.ndarray, dict]:
    """Simulate one run, returning its targets per round (T, N, 2) and its draw log (the
    run's D2D channel pair key under log["pair_key"])."""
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
        mc.simulate(mission, runs=1, seed=seed, per_round=True)  # every round a swarm_round
    finally:
        mc.BatchRng, mc.swarm_round = real_rng, real_round
    log = rec["rng"].log
    log["pair_key"] = int(rec["rng"].pair_keys("channel")[0])
    return np.array(positions), log
