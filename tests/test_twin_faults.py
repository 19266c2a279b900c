"""Faults around the twin server: signals, hostile datagrams, signing, silent vehicles."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml
from pymavlink.dialects.v20 import common as mavlink2

from mavswarm.mission import MissionError, parse_mission
from mavswarm.twin.link import Link
from mavswarm.twin.server import TwinOptions, run_mission
from mavswarm.twin.tlog import read_tlog
from sim_backend.fleet import Fleet, FleetConfig
from tests.conftest import free_port, mission_dict, summary

ROOT = Path(__file__).resolve().parents[1]
KEY_HEX = "00112233445566778899aabbccddeeff00112233445566778899aabbccddeeff"


def data_rows(out: Path) -> int:
    try:
        return max(0, len((out / "rounds.csv").read_text().splitlines()) - 1)
    except FileNotFoundError:
        return 0


@pytest.mark.timeout(120)
@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_holds_and_lands_flushes_files_and_exits_with_its_code(tmp_path, sig, code):
    mfile = tmp_path / "m.yaml"
    mfile.write_text(yaml.safe_dump(mission_dict(4, rounds=5000)))
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "mavswarm", "run", str(mfile), "--out",
                             str(out), "--quiet"], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 60
        while data_rows(out) < 6 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.1)
        assert data_rows(out) >= 6, proc.stderr.read().decode() if proc.poll() else "slow"
        proc.send_signal(sig)
        assert proc.wait(timeout=60) == code
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()
    s = summary(out)
    assert not s["complete"] and s["exit_code"] == code and sig.name in s["message"]
    assert (out / "INCOMPLETE").exists()
    rows = (out / "rounds.csv").read_text().splitlines()
    assert len(rows) - 1 >= 6 and all(r.count(",") == rows[0].count(",") for r in rows)
    for v in s["vehicles"]:
        labels = " ".join(v["commands"])
        assert "hold: ACCEPTED" in labels and "land: ACCEPTED" in labels
        assert v["end_state"] == "landed"  # confirmed landed and disarmed before exiting
    assert s["result"]["stop_reason"] == f"interrupted ({sig.name})"
    assert len(read_tlog(out / "mission.tlog")) == s["traffic"]["tlog_frames"]


def external_fleet(n: int, ports: list[int], key: bytes | None = None) -> Fleet:
    """A fleet laid out like PX4 SITL's API links: vehicle i sends to ports[i] first."""
    cfg = FleetConfig(count=n, listen_ports=[0] * n, send_ports=ports, lockstep=True,
                      homes_ne_m=[[50.0 + 10 * i, 60.0] for i in range(n)],
                      spill_ne_m=(300.0, 400.0), signing_key=key, seed=4)
    return Fleet(cfg).start()


@pytest.mark.timeout(120)
def test_connect_urls_like_px4_sitl_with_garbage_and_foreign_datagrams(tmp_path):
    """Vehicles send to udpin ports (as PX4 SITL does to 14540+i); a stray program sprays
    garbage, a foreign-sysid frame and a same-sysid frame at vehicle 0's port mid-mission:
    all are counted and dropped, the mission completes."""
    n = 3
    ports = [free_port() for _ in range(n)]
    stray = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    fake = Link(src_system=1, src_component=1)
    foreign = Link(src_system=77, src_component=1)
    hb = mavlink2.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3)

    def send_all() -> None:  # paced, so the kernel's receive buffer never overflows
        grams = [os.urandom(1 + k % 60) for k in range(200)] + [foreign.pack(hb), fake.pack(hb)]
        for k, gram in enumerate(grams):
            stray.sendto(gram, ("127.0.0.1", ports[0]))
            if k % 10 == 9:
                time.sleep(0.002)

    sprayer = threading.Thread(target=send_all)

    def spray(t: int, _fleet) -> None:
        if t == 2:
            sprayer.start()
        if t == 12:
            sprayer.join(10)

    data = mission_dict(n, rounds=14, vehicles={"connect": [f"udpin:127.0.0.1:{p}" for p in ports]})
    data["sensor"] = {"source": "vehicle"}
    fleet = external_fleet(n, ports)
    try:
        code = run_mission(parse_mission(data), tmp_path, progress=False,
                           options=TwinOptions(land_wait_s=20.0, on_round=spray))
    finally:
        fleet.stop()
        stray.close()
    assert code == 0
    s = summary(tmp_path)
    assert s["result"]["rounds"] == 14 and s["vehicles_mode"] == "connect"
    assert s["vehicles"][0]["drops"].get("foreign_address", 0) == 202
    assert [v["sysid"] for v in s["vehicles"]] == [1, 2, 3]
    dropped = sum(int(r.split(",")[21]) for r in (tmp_path / "rounds.csv").read_text()
                  .splitlines()[1:])
    assert dropped >= 202  # rounds.csv counts drops for the source address too


@pytest.mark.timeout(120)
def test_signing_live_and_unsigned_vehicles_are_ignored(tmp_path):
    n = 2
    key = bytes.fromhex(KEY_HEX)
    key_file = tmp_path / "swarm.key"
    key_file.write_text(KEY_HEX + "\n")
    key_file.chmod(0o600)
    m = parse_mission(mission_dict(n, rounds=5, signing_key_file=str(key_file)))
    assert run_mission(m, tmp_path / "signed", progress=False,
                       options=TwinOptions(land_wait_s=20.0)) == 0
    assert summary(tmp_path / "signed")["result"]["rounds"] == 5
    frames = read_tlog(tmp_path / "signed" / "mission.tlog")
    assert frames and all(f[2] & 1 for _, f in frames)  # every frame on the links is signed
    # vehicles that do not sign: every frame is dropped, so they never answer -> exit 2
    ports = [free_port() for _ in range(n)]
    data = mission_dict(n, rounds=5, signing_key_file=str(key_file),
                        vehicles={"connect": [f"udpin:127.0.0.1:{p}" for p in ports]})
    data["flight"]["connect_timeout_s"] = 2.0
    fleet = external_fleet(n, ports, key=None)
    try:
        code = run_mission(parse_mission(data), tmp_path / "unsigned", progress=False,
                           options=TwinOptions(land_wait_s=2.0))
    finally:
        fleet.stop()
    assert code == 2
    s = summary(tmp_path / "unsigned")
    assert "never answered" in s["message"] and not s["complete"]
    assert all(v["drops"].get("bad_signature", 0) > 0 for v in s["vehicles"])
    assert key  # the same key the mission carries


@pytest.mark.timeout(60)
def test_vehicles_that_never_answer_are_listed_and_exit_2(tmp_path):
    ports = [free_port() for _ in range(2)]
    data = mission_dict(2, vehicles={"connect": [f"udpout:127.0.0.1:{p}" for p in ports]})
    data["flight"]["connect_timeout_s"] = 1.0
    assert run_mission(parse_mission(data), tmp_path, progress=False,
                       options=TwinOptions(land_wait_s=1.0)) == 2
    s = summary(tmp_path)
    msg = s["message"]
    assert "2 never answered within 1 s" in msg and str(ports[0]) in msg and str(ports[1]) in msg
    assert s["result"]["stop_reason"] == "start-up failed"
    assert [v["end_state"] for v in s["vehicles"]] == ["never_connected"] * 2


@pytest.mark.timeout(60)
def test_a_port_in_use_or_a_bad_url_exits_2_naming_it_and_writes_nothing(tmp_path, capsys):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        port = busy.getsockname()[1]
        data = mission_dict(1, vehicles={"connect": [f"udpin:127.0.0.1:{port}"]})
        assert run_mission(parse_mission(data), tmp_path / "busy", progress=False) == 2
    err = capsys.readouterr().err
    assert f"udpin:127.0.0.1:{port}" in err and f"port {port} is already in use" in err
    assert not (tmp_path / "busy").exists()  # nothing half-written
    data = mission_dict(1, vehicles={"connect": ["udpin:nowhere"]})
    with pytest.raises(MissionError, match="vehicles.connect.url: bad link URL"):
        parse_mission(data)  # a bad URL fails when the mission loads, before anything runs
