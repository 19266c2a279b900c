# The spill search flown by 5 real ArduCopter 4.5.7 SITL autopilots, one per agent: the
# px4_sitl search, on ArduPilot's link layout. Start the instances first (docs/twin.md,
# "Against real ArduCopter SITL"), then:
#     mavswarm run missions/ardupilot_sitl.yaml
# The server detects ArduPilot from each HEARTBEAT and flies it as ArduCopter wants it:
# streams asked for with SET_MESSAGE_INTERVAL, FS_GCS_ENABLE = 5 (a lost server lands them),
# GUIDED, ARM, NAV_TAKEOFF to the vehicle's layer (metres above home), one setpoint per move
# (GUIDED holds it: nothing is re-streamed), LAND with DO_SET_MODE. Each instance is ready to
# arm ~41 s after the server connects (GPS and EKF), so the start-up takes about a minute.
# ArduCopter has no chemical sensor: the server computes each reading from the reported
# position with the mission's noise model (sensor.source: virtual).
name: ardupilot_sitl
seed: 2
rounds: 150
map: {width_m: 120, height_m: 80}
spill: {x_m: 90, y_m: 50}
agents: {count: 5}                   # one per ArduCopter instance (vehicles.connect below)

sensor:
  sigma_m: 1.0
  source: virtual        # d_hat = |p - spill| + N(0, sigma^2), computed in the server

pso: {c1: 2.0, c2: 2.0, inertia: 1.0, v_max_m: 5.0, random: uniform}
scheme: {kind: dt}
metrics: {arrival_radius_m: 10.0, fraction: 0.9, stop_at_fraction: true}

# Map corner (x = y = 0), about 20 m south and 30 m west of ArduPilot SITL's default home
# (CMAC, -35.3632621, 149.1652374, 584.09 m AMSL), so the instances start inside the map.
# Started without --home (two instances with --home failed here), every instance boots at
# that same home: the altitude layers keep them apart during take-off, then round 0 spreads
# them to the start positions.
origin: {lat_deg: -35.3634421, lon_deg: 149.1649070, alt_m: 584.09}

flight:
  takeoff_alt_m: 5.0
  altitude_step_m: 2.0     # instance i flies at 5 + 2 i m above its home
  arrival_tolerance_m: 1.0 # ArduCopter reaches a GUIDED target within ~0.5 m
  round_timeout_s: 15.0    # wall clock
  setpoint_rate_hz: 10.0   # PX4 only: ArduPilot holds a GUIDED target without a stream
  heartbeat_timeout_s: 3.0
  connect_timeout_s: 30.0
  max_alt_m: 120.0
  min_live_fraction: 0.9   # 5 of 5 must come up, else land what flew and exit 2
  land_timeout_s: 120.0    # LAND from 13 m at 0.5 m/s (LAND_SPEED) takes ~30 s

# ArduPilot SITL instance i (-I i) serves MAVLink on TCP 5760 + 10 i and waits at boot until
# a client connects there; `sitl_swarm.sh start 5` gives instance i system id i + 1. The
# server is that client (a TCP link per vehicle, sysid learned from its HEARTBEAT). With
# `--serial1 udpclient:127.0.0.1:P` an instance sends to UDP P instead: udpin:127.0.0.1:P.
vehicles:
  connect:
    - tcp:127.0.0.1:5760
    - tcp:127.0.0.1:5770
    - tcp:127.0.0.1:5780
    - tcp:127.0.0.1:5790
    - tcp:127.0.0.1:5800

gcs_forward: null   # e.g. udpout:127.0.0.1:14550: QGroundControl/MAVProxy see all five
signing_key_file: null
