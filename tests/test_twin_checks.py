"""Checks at mission load (URL forms, altitude layers) and of the ingest path (header-only
counting, unknown ids), and a vehicle whose sensor fails mid-mission."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from fastcrc.crc16 import mcrf4xx
from pymavlink.dialects.v20 import common as mavlink2

from mavswarm.mission import MissionError, parse_mission
from mavswarm.twin.link import RX, Link
from mavswarm.twin.server import TwinOptions, run_mission
from mavswarm.twin.vehicle_session import TWIN_DECODES
from tests.conftest import mission_dict

ROOT = Path(__file__).resolve().parents[1]


def connect(urls: list) -> dict:
    return mission_dict(len(urls), vehicles={"connect": urls})


@pytest.mark.parametrize("url", [
    "udpin://127.0.0.1:14540", "udpin://0.0.0.0:14540", "udpout://127.0.0.1:14580",
    "tcpout://127.0.0.1:5760", "tcp://127.0.0.1:5760", "tcpin://0.0.0.0:5760",
    "tcpin:127.0.0.1:5760", "serial:///dev/ttyUSB0:57600", "udpin:127.0.0.1:14540",
    "/dev/ttyACM0,115200"])
def test_mavsdk_and_pymavlink_urls_load(url):
    assert parse_mission(connect([url])).vehicles.connect[0].url == url


@pytest.mark.parametrize("url", [
    "udpin://nowhere.example:14540", "udp://localhost", "tcp://:5760", "ftp://127.0.0.1:21",
    "serial://ttyUSB0", "udpout:127.0.0.1:70000"])
def test_bad_urls_fail_at_load_naming_them(url):
    with pytest.raises(MissionError, match="vehicles.connect.url") as err:
        parse_mission(connect([url]))
    assert repr(url) in str(err.value)


@pytest.mark.timeout(60)
def test_cli_bad_url_exits_2_and_writes_nothing(tmp_path):
    mfile = tmp_path / "m.yaml"
    mfile.write_text(yaml.safe_dump(connect(["udpin://nowhere.example:14540"])))
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "mavswarm", "run", str(mfile), "--out", str(out),
                           "--quiet"], cwd=ROOT, capture_output=True, text=True, timeout=50)
    assert proc.returncode == 2
    assert "udpin://nowhere.example:14540" in proc.stderr
    assert not out.exists()


def _layers_ok(data: dict):
    m = parse_mission(data)
    m.flight.check_layers(m.agents.count)
    return m


def test_altitude_layers_are_checked_against_max_alt():
    ok = _layers_ok({"agents": {"count": 50}})  # 10 + 49 * 2 = 108 m <= 120 m
    assert ok.flight.layer_alt_m(49) == 108.0
    with pytest.raises(MissionError, match=r"flight.max_alt_m: the top altitude layer is 408 m"
                                           r".*only 56 layer\(s\) fit"):
        _layers_ok({"agents": {"count": 200}})
    with pytest.raises(MissionError, match="only 6 layer"):
        _layers_ok({"agents": {"count": 10}, "flight": {"max_alt_m": 20.0}})
    cyc = _layers_ok({"agents": {"count": 1000}, "flight": {"altitude_layers": 50}})
    assert [cyc.flight.layer_alt_m(i) for i in (0, 1, 49, 50, 999)] == [10, 12, 108, 10, 108]
    with pytest.raises(MissionError, match="flight.altitude_layers"):
        parse_mission({"flight": {"altitude_layers": 0}})
    with pytest.raises(MissionError, match="flight.min_live_fraction"):
        parse_mission({"flight": {"min_live_fraction": 1.5}})
    parse_mission({"agents": {"count": 10000}})  # offline runs have no altitudes


def test_a_mission_naming_real_vehicles_is_refused_at_load_when_its_layers_are_too_high():
    urls = [f"udpin:127.0.0.1:{15000 + i}" for i in range(60)]
    with pytest.raises(MissionError, match=r"flight.max_alt_m: .*only 56 layer\(s\) fit"):
        parse_mission({"agents": {"count": 60}, "vehicles": {"connect": urls}})
    m = parse_mission({"agents": {"count": 60}, "vehicles": {"connect": urls},
                       "flight": {"altitude_layers": 56}})
    assert m.flight.layer_alt_m(59) == m.flight.layer_alt_m(3)


@pytest.mark.timeout(60)
def test_cli_run_rejects_layers_above_max_alt_and_writes_nothing(tmp_path):
    mfile = tmp_path / "m.yaml"
    mfile.write_text(yaml.safe_dump({"agents": {"count": 200}}))
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "mavswarm", "run", str(mfile), "--out", str(out),
                           "--quiet"], cwd=ROOT, capture_output=True, text=True, timeout=50)
    assert proc.returncode == 2 and "only 56 layer(s) fit" in proc.stderr
    assert not out.exists()


def _frame(msg, sysid: int = 1) -> bytes:
    return Link(src_system=sysid, src_component=1).pack(msg)


def test_ingest_counts_unread_frames_from_the_header_and_checks_their_crc():
    link = Link(expected_sysid=1, decode=TWIN_DECODES)
    att = _frame(mavlink2.MAVLink_attitude_message(1, 0.1, 0.2, 0.3, 0, 0, 0))
    hb = _frame(mavlink2.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3))
    bad = bytearray(att)
    bad[-1] ^= 0xFF
    msgs = link.receive(att + hb + bytes(bad))
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"]  # ATTITUDE counted, not decoded
    assert link.traffic.msgs[(RX, "ATTITUDE")] == [1, len(att)]
    assert link.traffic.drops == {"bad_crc": 1}


def test_unknown_message_ids_are_counted_as_such_and_logged_not_dropped():
    body = bytearray([0xFD, 4, 0, 0, 7, 1, 1]) + (380).to_bytes(3, "little") + b"\x01\x02\x03\x04"
    frame = bytes(body) + mcrf4xx(bytes(body[1:]) + b"\x00", 0xFFFF).to_bytes(2, "little")
    logged = []
    for decode in (TWIN_DECODES, None):  # the fast path and the full decoder agree
        link = Link(expected_sysid=1, decode=decode, on_frame=lambda d, f: logged.append(f))
        assert link.receive(frame) == []
        assert link.traffic.msgs[(RX, "UNKNOWN_380")][0] == 1 and not link.traffic.drops
    assert logged == [frame, frame]


@pytest.mark.timeout(240)
def test_a_vehicle_whose_sensor_fails_stops_slowing_the_swarm(tmp_path):
    """Vehicle 1's sensor fails at round 2 (it still heartbeats): after a few stale rounds the
    swarm no longer waits for it; when it reports again it is waited for again."""
    timeouts: list[int] = []

    def faults(t: int, fleet) -> None:
        if t == 2:
            fleet.fail_sensor(1)
        if t == 14:
            fleet.fail_sensor(1, failed=False)

    data = mission_dict(4, rounds=20)
    data["flight"]["round_timeout_s"] = 4.0
    code = run_mission(parse_mission(data), tmp_path, progress=False,
                       options=TwinOptions(land_wait_s=60.0, on_round=faults))
    assert code == 0
    rows = [r.split(",") for r in (tmp_path / "rounds.csv").read_text().splitlines()[1:]]
    timeouts = [int(r[0]) for r in rows if r[23] == "1"]
    skipped = [int(r[0]) for r in rows if int(r[22]) > 0]
    # 3 rounds are waited out, then vehicle 1 is skipped until its sensor is back; the 12
    # rounds it spends without a sensor would all time out without the skip
    assert len(timeouts) <= 5, timeouts
    assert any(5 <= t <= 14 for t in skipped)
    events = [e["event"] for e in json.loads((tmp_path / "summary.json").read_text())
              ["vehicles"][1]["events"]]
    assert "stale: no longer waited for" in events and "reporting again" in events
