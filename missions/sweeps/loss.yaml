# Beyond the paper (its Sec. V): DT vs BS (K = 1) vs D2D (r = 200 m), 50 agents, as the
# per-transmission loss probability grows; 100 runs, 300 rounds.
name: loss
plots: loss         # the paper's figure layout (mavswarm.experiments)
mission: {name: paper, rounds: 300, agents: {count: 50}, metrics: {stop_at_fraction: false}}
runs: 100
seed: 0
grid:
  scheme.channel.loss: [0.0, 0.1, 0.2, 0.3, 0.4, 0.5]
cases:
  - {scheme.kind: dt}
  - {scheme.kind: bs, scheme.k: 1}
  - {scheme.kind: d2d, scheme.radius_m: 200}
