# A sweep: every cell is the base mission with the dotted overrides of one grid point and
# one case. `grid` is a cartesian product (last key fastest); each grid point is crossed with
# every case (cases innermost); a case's key overrides the grid's value for that key, and
# cells that end up with the same overrides are merged. The `{}` case keeps the plain grid,
# so this file has 2 x 3 x 3 = 18 dt/bs cells plus 3 x 3 = 9 d2d cells.
#   mavswarm sweep missions/sweeps/example.yaml --out runs/example
name: example
mission: ../spill_search.yaml      # base mission: a path (relative to this file) or a mapping
runs: 100                          # Monte-Carlo runs per cell (--runs overrides)
seed: 1                            # replaces the base mission's seed in every cell
set: {metrics.stop_at_fraction: false}   # applied to every cell first
grid:
  scheme.kind: [dt, bs]
  agents.count: [20, 50, 200]
  scheme.channel.loss: [0.0, 0.2, 0.4]
cases:
  - {}
  - {scheme.kind: d2d, scheme.radius_m: 50}
