# The paper's setup ("Massive Twinning to Enhance Emergent Intelligence", Sec. IV), flown live:
# 50 UAVs search a chemical spill with the modified PSO (Algorithm 1) under the digital-twin
# (DT) scheme. `mavswarm run` flies it over MAVLink on the embedded emulator; `mavswarm
# simulate` runs the same mission as Monte-Carlo. Every key is optional and every key is shown
# with its default, except: name (default mission), seed (default 0),
# metrics.stop_at_fraction (default false). Reference of every key: docs/mission.md.
name: spill_search
seed: 1                 # (default 0) all randomness derives from (seed, run index); recorded
runs: 100               # Monte-Carlo runs for `mavswarm simulate` (--runs overrides)
rounds: 300             # round limit T

map: {width_m: 640, height_m: 600}   # x east, y north, metres from the origin corner
spill: {x_m: 400, y_m: 300}          # true spill: only the world model and metrics read it
agents: {count: 50}                  # uniform at random on the map; live runs start where
                                     # `simulate` puts run 0's agents

sensor:
  sigma_m: 1.0          # d_hat = d + N(0, sigma^2)
  source: vehicle       # vehicle: the emulator's chemical sensor; virtual: computed in server
  plume: {q_g_s: 1000.0, d_m2_s: 1.0, floor_m: 0.01}   # C = Q / (4 pi D max(d, floor)),
                                                      # inverted to d_hat

pso:
  c1: 2.0
  c2: 2.0
  inertia: 1.0          # w in v <- w v + ...; the paper's formula has w = 1
  v_max_m: 5.0          # metres per round
  random: uniform       # r1, r2 ~ U(0,1) scalars; uniform2: per axis; normal: the paper's N^2
                        # (does not converge: negative weights push agents away)

scheme:
  kind: dt              # dt | bs | d2d
  radius_m: 50.0        # d2d coverage radius
  k: 1                  # bs inquiries per agent per round (null = all others)
  budget_per_round: null
  budget_total: null
  channel: {loss: 0.0, d2d_edge_loss: null, retries: 1, latency_ms: 0.0, jitter_ms: 0.0}
                        # per-transmission loss; offline dt tries per leg; live, for dt, the
                        # vehicle links carry this loss, latency and jitter (docs/twin.md)
  params: null          # a plug-in scheme's own parameters (docs/schemes.md)

metrics:
  arrival_radius_m: 10.0
  fraction: 0.9
  stop_at_fraction: true   # (default false) stop (and land) once 90% of agents are within

origin: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}   # map corner (0, 0)

flight:                  # live flights only
  takeoff_alt_m: 10.0
  altitude_step_m: 2.0   # vehicle i flies at takeoff_alt_m + i * altitude_step_m
  arrival_tolerance_m: 1.0
  round_timeout_s: 10.0
  setpoint_rate_hz: 10.0
  heartbeat_timeout_s: 3.0
  connect_timeout_s: 20.0
  max_alt_m: 120.0       # ceiling above home: a mission whose top layer exceeds it is refused
  altitude_layers: null  # N: vehicles cycle through N layers (null = one layer per vehicle)
  min_live_fraction: 0.9 # below this fraction ready after start-up: land what flew, exit 2
  land_timeout_s: 120.0  # landing is retried until every vehicle is confirmed down, this long

vehicles:
  emulate: {speed_factor: 20.0, lockstep: true, physics_hz: 50.0, gps_noise_m: 0.0,
            autopilot: px4, ready_delay_s: 2.0}   # autopilot: px4 | ardupilot
  # connect: ["udpin:127.0.0.1:14540", ...]   # real autopilots instead (see missions/px4_sitl.yaml)
  # link: {loss: 0.0, latency_ms: 0.0, jitter_ms: 0.0}   # bs/d2d only (default null: a clean
  #   companion link); for dt the vehicle links carry scheme.channel instead

gcs_forward: null        # e.g. "udpout:127.0.0.1:14550" to watch the swarm in QGroundControl
signing_key_file: null   # MAVLink 2 signing on every link: a 0600 file of 64 hex digits
signing_key_env: null    # ... or the name of an environment variable holding them
