# The spill search flown by 12 real PX4 v1.16 SITL autopilots (SIH quadrotors), one per agent:
# instances 9, 10 and 11 share PX4's offboard port 14549 (demultiplexed by sysid).
# Start the instances first (docs/twin.md, "Against real PX4 SITL"), then:
#     mavswarm run missions/px4_sitl_12.yaml
# PX4 has no chemical sensor, so the server computes each reading from the reported position
# with the mission's noise model (sensor.source: virtual). Same schema as spill_search.yaml.
name: px4_sitl_12
seed: 2                 # run 0 of this seed reaches 90% offline too (3 agents: ~80% of runs do)
rounds: 150
map: {width_m: 120, height_m: 80}    # small map: PX4 SITL instances boot next to each other
spill: {x_m: 90, y_m: 50}
agents: {count: 12}                  # one per PX4 instance (vehicles.connect below)

sensor:
  sigma_m: 1.0
  source: virtual        # d_hat = |p - spill| + N(0, sigma^2), computed in the server

pso: {c1: 2.0, c2: 2.0, inertia: 1.0, v_max_m: 5.0, random: uniform}
scheme: {kind: dt}
metrics: {arrival_radius_m: 10.0, fraction: 0.9, stop_at_fraction: true}

# Map corner (x = y = 0), about 20 m south-west of PX4 SIH's default home
# (SIH_LOC_LAT0/LON0 = 47.397742, 8.545594), so the instances start inside the map.
origin: {lat_deg: 47.397562, lon_deg: 8.545328, alt_m: 488.0}

flight:
  takeoff_alt_m: 5.0
  altitude_step_m: 2.0     # instance i flies at 5 + 2 i m above its home (top: 27 m)
  # the swarm first flies to run 0's start positions (spread on the map), then searches
  arrival_tolerance_m: 1.0 # PX4 hovers within a few decimetres; >= 1 m (docs/twin.md)
  round_timeout_s: 15.0    # wall clock
  setpoint_rate_hz: 10.0   # wall clock; PX4 leaves OFFBOARD ~1 s after the stream stops
  heartbeat_timeout_s: 3.0
  connect_timeout_s: 30.0
  max_alt_m: 120.0         # no layer above this
  min_live_fraction: 0.9   # 11 of 12 must come up, else land what flew and exit 2
  land_timeout_s: 120.0    # retry NAV_LAND / DISARM until each is confirmed down, this long

# PX4 SITL instance i sends its offboard/API link from UDP 14580+i to 127.0.0.1:14540+i.
# The server binds 14540+i (a fixed port, so restarting the server is safe: PX4 locks onto
# the first client) and accepts only datagrams from PX4's own port (?peer=...).
# Instances >= 9 all send to 14549 (each from its own port 14580+i): list one shared
# udpin:127.0.0.1:14549 for each with its sysid (i+1), e.g. {url: "udpin:127.0.0.1:14549",
# sysid: 10}; the server answers each at its own address. Or udpout:127.0.0.1:14580+i.
vehicles:
  connect:
    - udpin:127.0.0.1:14540?peer=127.0.0.1:14580
    - udpin:127.0.0.1:14541?peer=127.0.0.1:14581
    - udpin:127.0.0.1:14542?peer=127.0.0.1:14582
    - udpin:127.0.0.1:14543?peer=127.0.0.1:14583
    - udpin:127.0.0.1:14544?peer=127.0.0.1:14584
    - udpin:127.0.0.1:14545?peer=127.0.0.1:14585
    - udpin:127.0.0.1:14546?peer=127.0.0.1:14586
    - udpin:127.0.0.1:14547?peer=127.0.0.1:14587
    - udpin:127.0.0.1:14548?peer=127.0.0.1:14588
    - {url: "udpin:127.0.0.1:14549", sysid: 10}
    - {url: "udpin:127.0.0.1:14549", sysid: 11}
    - {url: "udpin:127.0.0.1:14549", sysid: 12}

gcs_forward: null   # QGroundControl already gets every PX4 instance on 14550
signing_key_file: null   # MAVLink 2 signing: a 0600 file of 64 hex digits (docs/twin.md, Signing)
