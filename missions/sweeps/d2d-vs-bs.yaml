# The paper's Fig. "Convergence of Alg. 1 upon networking schemes" (Sec. IV-A): 50 agents,
# D2D with coverage radius r, BS with K inquiries per agent and round, DT for reference;
# 300 runs per setting, 300 rounds, no early stop (the curves run to the round limit).
# `mavswarm experiment d2d-vs-bs` runs this file and draws the paper's two panels.
name: d2d-vs-bs
plots: d2d-vs-bs         # the paper's figure layout (mavswarm.experiments)
mission: {name: paper, rounds: 300, agents: {count: 50}, metrics: {stop_at_fraction: false}}
runs: 300
seed: 0
cases:
  - {scheme.kind: d2d, scheme.radius_m: 10}
  - {scheme.kind: d2d, scheme.radius_m: 25}
  - {scheme.kind: d2d, scheme.radius_m: 50}
  - {scheme.kind: d2d, scheme.radius_m: 100}
  - {scheme.kind: d2d, scheme.radius_m: 200}
  - {scheme.kind: bs, scheme.k: 1}
  - {scheme.kind: bs, scheme.k: 2}
  - {scheme.kind: bs, scheme.k: 5}
  - {scheme.kind: bs, scheme.k: 10}
  - {scheme.kind: bs, scheme.k: 49}
  - {scheme.kind: dt}
