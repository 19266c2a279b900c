"""The twin server flies ArduPilot: the emulator's ArduCopter personality stands in for
ArduCopter SITL (TCP per vehicle, no stream until asked, GUIDED, readiness delay, GCS
failsafe). Real pymavlink over real loopback sockets; outcome assertions only."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from mavswarm.mission import parse_mission
from mavswarm.twin.server import TwinOptions, run_mission
from sim_backend.fleet import Fleet, FleetConfig
from tests.test_twin_live import rounds_csv, small_mission, summary
from tests.test_twin_px4_layout import free_ports

ROOT = Path(__file__).resolve().parents[1]
COPTER_LAND, COPTER_GUIDED = 9, 4


def _events(s: dict, i: int) -> list[str]:
    return [e["event"] for e in s["vehicles"][i]["events"]]


@pytest.mark.timeout(300)
def test_embedded_ardupilot_fleet_converges_with_one_setpoint_frame_per_move(tmp_path):
    """vehicles.emulate.autopilot: ardupilot: the sessions detect ArduPilot, configure its
    streams and GCS failsafe, fly GUIDED without re-streaming, land with LAND."""
    n = 5
    mission = small_mission(n=n, seed=1, vehicles={"emulate": {
        "speed_factor": 20.0, "autopilot": "ardupilot", "ready_delay_s": 3.0}})
    assert run_mission(mission, tmp_path, progress=False,
                       options=TwinOptions(land_wait_s=90.0)) == 0
    s = summary(tmp_path)
    assert s["result"]["stop_reason"] == "stop criterion"
    assert s["end_states"] == {"landed": n}
    for i in range(n):
        ev = _events(s, i)
        assert ev[0] == "connected (ardupilot)"
        assert "param FS_GCS_ENABLE = 5 confirmed" in ev and "guided" in ev
        v = s["vehicles"][i]
        assert v["setpoint_restreams"] == 0
        assert v["commands"].get("land: ACCEPTED", 0) >= 1  # DO_SET_MODE LAND
        assert not any(k.startswith("interval") and "ACCEPTED" not in k for k in v["commands"])
    rows = rounds_csv(tmp_path)
    for row in rows[1:]:
        assert int(row["decision_tx"]) == int(row["live"]) == n
        assert int(row["decision_msgs"]) == int(row["model_tx"]) == 2 * n
    # the downlink of the rounds: their setpoints plus the 1 Hz GCS heartbeat per vehicle
    # (which arms ArduPilot's GCS failsafe), nothing re-streamed
    tx = sum(int(r["tx_msgs"]) for r in rows[1:])
    setpoints = sum(int(r["decision_tx"]) for r in rows[1:])
    wall = float(rows[-1]["wall_s"]) - float(rows[0]["wall_s"])
    assert setpoints <= tx <= setpoints + n * (wall + 2 * len(rows)) + 10 * n


@pytest.mark.timeout(300)
def test_ardupilot_sitl_mission_flies_on_tcp_layout(tmp_path):
    """missions/ardupilot_sitl.yaml unchanged but for the ports: five emulated ArduCopters on
    TCP, all booted at the same home, as SITL instances started without --home."""
    data = yaml.safe_load((ROOT / "missions" / "ardupilot_sitl.yaml").read_text())
    n = data["agents"]["count"]
    mission0 = parse_mission(data)
    o = mission0.origin
    cfg = FleetConfig(count=n, listen_ports=[0] * n, send_ports=[None] * n,
                      tcp_ports=[0] * n, autopilot="ardupilot", ready_delay_s=5.0,
                      origin=(o.lat_deg, o.lon_deg, o.alt_m), speed_factor=4.0,
                      homes_ne_m=[[20.0, 30.0]] * n, seed=4)
    with Fleet(cfg) as fleet:
        data["vehicles"]["connect"] = [f"tcp:{h}:{p}" for h, p in
                                       (fleet.tcp_endpoint(i) for i in range(n))]
        code = run_mission(parse_mission(data), tmp_path, progress=False,
                           options=TwinOptions(land_wait_s=120.0))
        states = [fleet.state(i) for i in range(n)]
    assert code == 0
    s = summary(tmp_path)
    assert s["result"]["stop_reason"] == "stop criterion"
    assert s["end_states"] == {"landed": n}
    assert [v["sysid"] for v in s["vehicles"]] == list(range(1, n + 1))
    assert all(not st["armed"] and st["custom_mode"] == COPTER_LAND for st in states)
    assert s["traffic"]["decision_msgs"] == s["traffic"]["model_tx"]


@pytest.mark.timeout(300)
def test_px4_and_ardupilot_fly_one_mission(tmp_path):
    """Two emulated PX4 (UDP, PX4's API layout) and two ArduCopters (TCP) in one swarm: each
    session runs its autopilot's sequence; all land."""
    ports = free_ports(4)
    data = yaml.safe_load((ROOT / "missions" / "px4_sitl.yaml").read_text())
    data["agents"]["count"] = 4
    data["flight"]["min_live_fraction"] = 1.0
    mission0 = parse_mission({**data, "vehicles": {"emulate": {}}})
    o = mission0.origin
    common = dict(origin=(o.lat_deg, o.lon_deg, o.alt_m), speed_factor=4.0)
    px4 = FleetConfig(count=2, listen_ports=ports[2:], send_ports=ports[:2],
                      homes_ne_m=[[20.0, 20.0], [20.0, 28.0]], seed=1, **common)
    copters = FleetConfig(count=2, listen_ports=[0, 0], send_ports=[None, None],
                          tcp_ports=[0, 0], sysids=[3, 4], autopilot="ardupilot",
                          ready_delay_s=2.0, homes_ne_m=[[28.0, 20.0], [28.0, 28.0]], seed=2,
                          **common)
    with Fleet(px4), Fleet(copters) as ap:
        data["vehicles"]["connect"] = [
            f"udpin:127.0.0.1:{ports[0]}?peer=127.0.0.1:{ports[2]}",
            f"udpin:127.0.0.1:{ports[1]}?peer=127.0.0.1:{ports[3]}",
            *(f"tcp:{h}:{p}" for h, p in (ap.tcp_endpoint(i) for i in range(2)))]
        code = run_mission(parse_mission(data), tmp_path, progress=False,
                           options=TwinOptions(land_wait_s=120.0))
    assert code == 0
    s = summary(tmp_path)
    assert s["end_states"] == {"landed": 4}
    assert [_events(s, i)[0] for i in range(4)] == ["connected (px4)"] * 2 + [
        "connected (ardupilot)"] * 2
    assert [x["autopilot"] for x in s["vehicles"]] == ["px4"] * 2 + ["ardupilot"] * 2
    assert all("offboard" in _events(s, i) for i in (0, 1))
    assert all("guided" in _events(s, i) for i in (2, 3))
    v = s["vehicles"]
    assert v[0]["setpoint_restreams"] > 0 and v[2]["setpoint_restreams"] == 0
    assert "land: ACCEPTED" in v[0]["commands"] and "land: ACCEPTED" in v[2]["commands"]


def _wait(pred, timeout_s: float, poll_s: float = 0.2) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(poll_s)
    return False


def _control(port: int, line: str) -> str:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(5.0)
        s.sendto(line.encode(), ("127.0.0.1", port))
        return s.recvfrom(65536)[0].decode()


@pytest.mark.timeout(300)
def test_killed_server_is_answered_by_ardupilot_gcs_failsafe(tmp_path):
    """`mavswarm emulate --autopilot ardupilot` on TCP, `mavswarm run` against it, SIGKILL the
    server in flight (no landing from it): the GCS failsafe the server configured lands and
    disarms every vehicle ~FS_GCS_TIMEOUT (5 s) after its last heartbeat."""
    n = 2
    tcp = free_ports(1)[0]
    while not all(_port_free(tcp + 10 * i) for i in range(n)):
        tcp = free_ports(1)[0]
    ctl = free_ports(1)[0]
    data = yaml.safe_load((ROOT / "missions" / "ardupilot_sitl.yaml").read_text())
    data["agents"]["count"] = n
    data["rounds"] = 1000
    data["metrics"]["stop_at_fraction"] = False
    data["vehicles"]["connect"] = [f"tcp:127.0.0.1:{tcp + 10 * i}" for i in range(n)]
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(data))
    o = data["origin"]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    emu = subprocess.Popen(
        [sys.executable, "-m", "mavswarm", "emulate", "--autopilot", "ardupilot",
         "--count", str(n), "--tcp-base-port", str(tcp), "--control-port", str(ctl),
         "--speed-factor", "3", f"--origin={o['lat_deg']},{o['lon_deg']},{o['alt_m']}",
         "--spacing", "8", "--udpin", "--listen-base-port", str(free_ports(1)[0])],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    server = None
    try:
        assert _wait(lambda: _try_control(ctl), 30.0), "emulator did not start"
        server = subprocess.Popen(
            [sys.executable, "-m", "mavswarm", "run", str(tmp_path / "m.yaml"), "--out",
             str(tmp_path / "run"), "--quiet"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)

        def state(i: int) -> dict:
            return json.loads(_control(ctl, f"state {i}").removeprefix("ok "))

        flying = _wait(lambda: all(state(i)["armed"] and state(i)["height_m"] > 4.0
                                   for i in range(n)), 180.0)
        assert flying, server.stdout.read() if server.poll() is not None else "not flying"
        time.sleep(1.0)
        server.send_signal(signal.SIGKILL)  # the server dies: nobody lands the vehicles ...
        server.wait(10)
        t_kill = time.monotonic()
        assert all(state(i)["armed"] for i in range(n))
        # ... but ArduPilot's GCS failsafe does (FS_GCS_ENABLE = 5, set by the server)
        down = _wait(lambda: all(not state(i)["armed"] and state(i)["height_m"] < 0.3
                                 for i in range(n)), 120.0)
        assert down, [state(i) for i in range(n)]
        assert all(state(i)["mode"] == "LAND" for i in range(n))
        assert time.monotonic() - t_kill > 3.0  # not before FS_GCS_TIMEOUT (sim 5 s at 3x)
    finally:
        _stop(server, emu)


def _stop(*procs: subprocess.Popen | None) -> None:
    """SIGINT each process still running (it lands or stops what it runs), then kill."""
    for p in procs:
        if p is not None and p.poll() is None:
            p.send_signal(signal.SIGINT)
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def _port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
            return True
        except OSError:
            return False


def _try_control(port: int) -> bool:
    try:
        return _control(port, "ping").startswith("ok")
    except OSError:
        return False


def _ap_mission(n: int, **extra) -> dict:
    from tests.test_twin_faults import mission_dict

    data = mission_dict(n, **extra)
    data["vehicles"] = {"emulate": {"speed_factor": 20.0, "autopilot": "ardupilot"}}
    return data


@pytest.mark.timeout(180)
def test_sigint_mid_mission_lands_every_ardupilot_vehicle(tmp_path):
    """Issue 7's rules for ArduPilot: Ctrl-C in the rounds lands all (DO_SET_MODE LAND),
    each confirmed landed and disarmed, exit 130, stop reason says so."""
    from tests.test_twin_faults import data_rows

    mfile = tmp_path / "m.yaml"
    mfile.write_text(yaml.safe_dump(_ap_mission(3, rounds=5000)))
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "mavswarm", "run", str(mfile), "--out",
                             str(out), "--quiet"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while data_rows(out) < 4 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.1)
        assert data_rows(out) >= 4, proc.stderr.read().decode() if proc.poll() else "slow"
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=90) == 130
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()
    s = summary(out)
    assert s["result"]["stop_reason"] == "interrupted (SIGINT)"
    assert s["end_states"] == {"landed": 3}
    for v in s["vehicles"]:
        assert "land: ACCEPTED" in v["commands"] and "hold: ACCEPTED" not in v["commands"]


@pytest.mark.timeout(240)
def test_ardupilot_lost_vehicles_honest_fraction_and_end_states(tmp_path):
    """Two of three ArduCopters go silent at round 2; the swarm flies on with one; vehicle 1
    comes back after landing began and is landed, vehicle 2 never does: unreachable, exit 3;
    `within` and the stop criterion count the whole swarm."""
    def kill(t: int, fleet) -> None:
        if t == 2:
            fleet.kill(1)
            fleet.kill(2)

    def revive_later(fleet) -> None:
        fleet.revive(1)

    data = _ap_mission(3, rounds=12, metrics={"stop_at_fraction": True, "fraction": 0.5})
    data["flight"]["min_live_fraction"] = 0.3
    code = run_mission(parse_mission(data), tmp_path, progress=False,
                       options=TwinOptions(land_wait_s=40.0, on_round=kill,
                                           on_land=revive_later))
    s = summary(tmp_path)
    assert code == 3, s["message"]
    assert [v["end_state"] for v in s["vehicles"]] == ["landed", "landed", "unreachable"]
    assert s["not_down"] == [2] and s["lost_ever"] == 2 and s["lost_at_end"] == 1
    final = s["result"]["final"]
    assert final["live"] == 1 and final["within"] <= 1 / 3 + 1e-9
    assert s["result"]["stop_reason"] == "round limit"


@pytest.mark.timeout(300)
def test_server_started_before_the_copters_listen_connects_when_they_do(tmp_path):
    """`mavswarm run` first, `mavswarm emulate --autopilot ardupilot` 3 s later (as when the
    server is started with SITL instances still booting): the TCP links are refused, keep
    trying, connect when the copters listen, and the mission flies and lands them."""
    n = 2
    tcp = free_ports(1)[0]
    while not all(_port_free(tcp + 10 * i) for i in range(n)):
        tcp = free_ports(1)[0]
    data = yaml.safe_load((ROOT / "missions" / "ardupilot_sitl.yaml").read_text())
    data["agents"]["count"] = n
    data["rounds"] = 4
    data["metrics"]["stop_at_fraction"] = False
    data["flight"]["connect_timeout_s"] = 60.0
    data["vehicles"]["connect"] = [f"tcp:127.0.0.1:{tcp + 10 * i}" for i in range(n)]
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(data))
    o = data["origin"]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    server = subprocess.Popen(
        [sys.executable, "-m", "mavswarm", "run", str(tmp_path / "m.yaml"), "--out",
         str(tmp_path / "run"), "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    emu = None
    try:
        time.sleep(3.0)
        assert server.poll() is None, server.stdout.read()  # refused links are no error
        emu = subprocess.Popen(
            [sys.executable, "-m", "mavswarm", "emulate", "--autopilot", "ardupilot",
             "--count", str(n), "--tcp-base-port", str(tcp), "--control-port",
             str(free_ports(1)[0]), "--speed-factor", "3",
             f"--origin={o['lat_deg']},{o['lon_deg']},{o['alt_m']}", "--spacing", "8",
             "--udpin", "--listen-base-port", str(free_ports(1)[0])],
            stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, env=env)
        code = server.wait(240)
        out = server.stdout.read()
    finally:
        _stop(server, emu)
        server.stdout.close()
    s = summary(tmp_path / "run")
    assert code == 0, out
    assert s["end_states"] == {"landed": n} and s["result"]["rounds"] == 4
    for i in range(n):
        ev = _events(s, i)
        assert ev[0].startswith(f"link connected (127.0.0.1:{tcp + 10 * i}, after ")
        assert ev[1] == "connected (ardupilot)"


@pytest.mark.timeout(240)
def test_guided_re_entered_after_a_server_stall_gets_its_target_again(tmp_path):
    """A server stall longer than FS_GCS_TIMEOUT (5 s; the emulator keeps failsafe time on
    the wall clock, as a real autopilot does: here a 6 s stall) puts
    every copter in LAND (the GCS failsafe, as seen on real ArduCopter when the first live
    round stalled the event loop). The server re-enters GUIDED; GUIDED then holds where it is,
    so the round's target is sent again (ArduPilot gets no setpoint stream) and the next
    rounds are reported by every vehicle instead of timing out."""
    def stall(t: int, _fleet) -> None:
        if t == 2:
            time.sleep(6.0)  # blocks the event loop: no GCS heartbeat

    data = _ap_mission(3, rounds=7, flight={"takeoff_alt_m": 8.0, "heartbeat_timeout_s": 8.0,
                                            "round_timeout_s": 10.0})
    data["vehicles"]["emulate"]["speed_factor"] = 3.0
    code = run_mission(parse_mission(data), tmp_path, progress=False,
                       options=TwinOptions(land_wait_s=90.0, on_round=stall))
    s = summary(tmp_path)
    assert code == 0, s["message"]
    assert s["end_states"] == {"landed": 3}
    for i in range(3):
        assert "guided re-entered" in _events(s, i)  # the failsafe did take them out
        assert s["vehicles"][i]["setpoint_restreams"] >= 1  # the target, once more
    rows = rounds_csv(tmp_path)
    assert len(rows) == 8
    assert all(int(r["reports"]) == 3 and int(r["stale"]) == 0 for r in rows[4:])


def _emulate_one(port: int, origin: dict, env: dict) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "mavswarm", "emulate", "--autopilot", "ardupilot", "--count", "1",
         "--tcp-base-port", str(port), "--control-port", str(free_ports(1)[0]),
         "--speed-factor", "3", f"--origin={origin['lat_deg']},{origin['lon_deg']},"
         f"{origin['alt_m']}", "--udpin", "--listen-base-port", str(free_ports(1)[0])],
        stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, env=env)


@pytest.mark.timeout(300)
def test_a_restarted_copter_is_reconnected_reconfigured_and_flies_again(tmp_path):
    """Two emulated ArduCopters, one `mavswarm emulate` process each, over TCP; the second is
    SIGKILLed at round 3 and started again (a fresh boot: on the ground, disarmed, nothing
    streamed). The server's TCP link reconnects, asks again for the streams and the GCS
    failsafe the restarted autopilot forgot, the vehicle rejoins, takes off again and flies
    the rounds; at the end both are landed."""
    ports = [free_ports(1)[0] for _ in range(2)]
    data = yaml.safe_load((ROOT / "missions" / "ardupilot_sitl.yaml").read_text())
    data["agents"]["count"] = 2
    data["rounds"] = 100
    data["metrics"]["stop_at_fraction"] = False
    data["flight"]["min_live_fraction"] = 0.5
    data["vehicles"]["connect"] = [f"tcp:127.0.0.1:{p}" for p in ports]
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(data))
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    emus = [_emulate_one(p, data["origin"], env) for p in ports]
    out = tmp_path / "run"
    server = None
    try:
        assert _wait(lambda: all(not _port_free(p) for p in ports), 30.0)
        server = subprocess.Popen(
            [sys.executable, "-m", "mavswarm", "run", str(tmp_path / "m.yaml"), "--out",
             str(out), "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            env=env)

        def rows() -> int:
            path = out / "rounds.csv"
            return len(path.read_text().splitlines()) - 1 if path.exists() else 0

        assert _wait(lambda: rows() >= 3 or server.poll() is not None, 180.0)
        assert server.poll() is None, server.stdout.read()
        emus[1].send_signal(signal.SIGKILL)
        emus[1].wait(10)
        time.sleep(1.0)
        emus[1] = _emulate_one(ports[1], data["origin"], env)
        code = server.wait(240)
        text = server.stdout.read()
    finally:
        _stop(server, *emus)
        if server is not None:
            server.stdout.close()
    s = summary(out)
    assert code == 0, text
    assert s["end_states"] == {"landed": 2} and s["lost_ever"] == 1
    assert s["result"]["final"]["live"] == 2  # back in the rounds at the end
    ev = _events(s, 1)
    closed = next(k for k, e in enumerate(ev) if e.startswith("link closed"))
    back = next(k for k, e in enumerate(ev) if e.startswith("link connected"))
    assert closed < back < ev.index("rejoined")
    after = ev[ev.index("rejoined"):]
    assert "param FS_GCS_ENABLE = 5 confirmed" in after and "guided" in after
    assert _events(s, 0).count("guided") == 1  # the other one flew on undisturbed
