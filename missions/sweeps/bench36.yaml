# bench/bench_sweep.py: 3 schemes x 3 swarm sizes x 4 loss values = 36 cells, 100 runs,
# 300 rounds each (no early stop, so every run costs the same 300 rounds).
name: bench36
mission: {name: bench, rounds: 300, metrics: {stop_at_fraction: false}}
runs: 100
seed: 0
grid:
  scheme.kind: [dt, bs, d2d]
  agents.count: [20, 50, 200]
  scheme.channel.loss: [0.0, 0.1, 0.2, 0.4]
