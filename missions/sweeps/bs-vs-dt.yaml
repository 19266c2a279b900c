# The paper's Fig. "Convergence of Alg. 1 upon agent number" (Sec. IV-B): BS vs DT for
# I = 5..200 agents under 1000 radio transmissions, as a total budget (BS K = 1, the
# cheapest BS round; each run stops when its next round would exceed it) and per round
# (BS K = min(I-1, floor(1000/4I)), DT serves up to 500 agents); 50 runs, 300 rounds.
name: bs-vs-dt
plots: bs-vs-dt         # the paper's figure layout (mavswarm.experiments)
mission: {name: paper, rounds: 300, metrics: {stop_at_fraction: false}}
runs: 50
seed: 0
grid:
  agents.count: [5, 10, 20, 50, 100, 200]
cases:
  - {scheme.kind: bs, scheme.k: 1, scheme.budget_total: 1000}
  - {scheme.kind: dt, scheme.budget_total: 1000}
  - {scheme.kind: bs, scheme.k: null, scheme.budget_per_round: 1000}
  - {scheme.kind: dt, scheme.budget_per_round: 1000}
