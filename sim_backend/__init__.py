"""PX4-compatible kinematic MAVLink vehicle emulator: a fleet of N vehicles in one process.

Public API: `sim_backend.fleet.Fleet` / `FleetConfig` (sockets, clock, faults),
`mavswarm.geodesy` (local tangent plane, shared with the twin), `sim_backend.sensor` (CHEM
reading and inversion),
`sim_backend.engine.Engine` (the same fleet without sockets), `sim_backend.cli` (command line).
"""
