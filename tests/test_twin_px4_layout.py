"""missions/px4_sitl.yaml flown unchanged but for the ports: the emulator stands in for the
PX4 SITL instances on PX4's link layout (vehicle sends from its own port to the server's fixed
port first, `udpin:...?peer=...`), with the virtual sensor. Free ports, never 14540+."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from mavswarm.mission import parse_mission
from mavswarm.twin.server import TwinOptions, run_mission
from sim_backend.fleet import Fleet, FleetConfig
from tests.conftest import free_ports

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.timeout(120)
def test_px4_sitl_mission_flies_on_px4_link_layout_with_virtual_sensor(tmp_path):
    data = yaml.safe_load((ROOT / "missions" / "px4_sitl.yaml").read_text())
    n = data["agents"]["count"]
    ports = free_ports(2 * n)
    server_ports, vehicle_ports = ports[:n], ports[n:]
    data["vehicles"]["connect"] = [f"udpin:127.0.0.1:{s}?peer=127.0.0.1:{v}"
                                   for s, v in zip(server_ports, vehicle_ports, strict=True)]
    mission = parse_mission(data)
    o = mission.origin
    # like PX4 SIH instances: booted next to each other, ~20 m inside the map corner
    cfg = FleetConfig(count=n, listen_ports=vehicle_ports, send_ports=server_ports,
                      origin=(o.lat_deg, o.lon_deg, o.alt_m), lockstep=True,
                      homes_ne_m=[[20.0, 20.0 + 7.6 * i] for i in range(n)], seed=9)
    with Fleet(cfg):
        code = run_mission(mission, tmp_path, progress=False,
                           options=TwinOptions(land_wait_s=20.0))
    assert code == 0
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["sensor_source"] == "virtual" and s["vehicles_mode"] == "connect"
    assert s["result"]["stop_reason"] == "stop criterion"
    assert [v["sysid"] for v in s["vehicles"]] == list(range(1, n + 1))
    assert all(v["phase"] == "done" for v in s["vehicles"])
    # real PX4 gets the stream plan over the link: the emulator answers it (ACCEPTED/DENIED)
    assert any(k.startswith("interval 33") for k in s["vehicles"][0]["commands"])
    # ... and a rejection is reported with its MAV_RESULT (the emulator has no ODOMETRY stream)
    rejected = {(r["label"], r["result"]) for r in s["vehicles"][0]["commands_not_accepted"]}
    assert ("interval 331", "DENIED") in rejected
    assert s["traffic"]["decision_msgs"] == s["traffic"]["model_tx"]
