"""`python -m sim_backend` (= `mavswarm emulate`): bad arguments, a live run, control, signals."""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from sim_backend.cli import add_emulate_arguments, config_from_args, run_emulate
from sim_backend.client import MavClient, free_udp_port

pytestmark = pytest.mark.timeout(90)
ROOT = Path(__file__).resolve().parents[1]


def run_cli(*argv: str, timeout: float = 30) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sim_backend", *argv], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("argv,flag,value", [
    (["--origin", "1,2"], "--origin", "'1,2'"),
    (["--speed-factor", "-3"], "--speed-factor", "'-3'"),
    (["--count", "zero"], "--count", "'zero'"),
    (["--base-port", "70000"], "--base-port", "'70000'"),
    (["--signing-key-env", "NO_SUCH_VAR_8"], "--signing-key-env", "NO_SUCH_VAR_8"),
    (["--seed", "-1"], "--seed", "'-1'"),
    (["--host", "no.such.host"], "--host", "'no.such.host'"),
    (["--bind-host", "example.com"], "--bind-host", "'example.com'"),
    (["--count", "99999999999"], "--count", "'99999999999'"),
    (["--spacing", "1e300"], "--spacing", "'1e300'"),
    (["--gps-noise", "nan"], "--gps-noise", "'nan'"),
    (["--origin", "0,0,1e300"], "--origin", "'0,0,1e300'"),
    (["--duration", "inf"], "--duration", "'inf'"),
    (["--count", "41"], "--count", "14580"),
    (["--sigma", "-1"], "--sigma", "-1"),
    (["--stream-rate", "VFR_HUD"], "--stream-rate", "'VFR_HUD'"),
    (["--stream-rate", "NOPE=1"], "--stream-rate", "'NOPE'"),
    (["--datalink-loss-action", "7"], "--datalink-loss-action", "7"),
    (["--udpin", "--gcs-port", "14550"], "--gcs-port", "--udpin"),
])
def test_bad_arguments_exit_2_naming_flag_and_value(argv, flag, value) -> None:
    r = run_cli(*argv)
    assert r.returncode == 2
    assert flag in r.stderr and value in r.stderr


def test_config_from_args_defaults_and_overrides() -> None:
    p = argparse.ArgumentParser()
    add_emulate_arguments(p)
    cfg = config_from_args(p.parse_args([]))
    assert cfg.count == 1 and cfg.base_port == 14540 and cfg.listen() == [14580]
    cfg = config_from_args(p.parse_args(["--count", "3", "--origin", "10,20,30", "--udpin",
                                         "--base-port", "20000", "--seed", "4", "--lockstep"]))
    assert cfg.origin == (10.0, 20.0, 30.0) and cfg.sends() == [None] * 3
    assert cfg.listen() == [20040, 20041, 20042] and cfg.seed == 4 and cfg.lockstep
    assert cfg.datalink_loss_action == 0 and cfg.stream_rates_hz is None
    assert config_from_args(p.parse_args(["--count", "2", "--gcs-port", "14550"])).sends() == \
        [14550, 14550]
    cfg = config_from_args(p.parse_args(["--datalink-loss-action", "2", "--stream-rate",
                                         "vfr_hud=4", "--stream-rate", "ATTITUDE=0"]))
    assert cfg.datalink_loss_action == 2
    assert cfg.rates_hz()[74] == 4.0 and cfg.rates_hz()[30] == 0.0


def test_run_emulate_in_process_for_a_duration(capsys) -> None:
    p = argparse.ArgumentParser()
    add_emulate_arguments(p)
    port = free_udp_port()
    args = p.parse_args(["--udpin", "--listen-base-port", str(port), "--duration", "0.5"])
    assert run_emulate(args) == 0
    out = capsys.readouterr().out
    assert f"listens on 127.0.0.1:{port}" in out and "stopped" in out


def _start(*argv: str) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-m", "sim_backend", *argv], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    assert "listens on" in line, (line, proc.stderr.read() if proc.poll() is not None else "")
    return proc


def _control(port: int, line: str) -> str:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(3.0)
        s.sendto(line.encode(), ("127.0.0.1", port))
        return s.recv(65535).decode().strip()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_subprocess_fleet_control_socket_and_clean_exit(sig) -> None:
    listen, control = free_udp_port(), free_udp_port()
    proc = _start("--count", "1", "--udpin", "--listen-base-port", str(listen),
                  "--control-port", str(control), "--speed-factor", "2")
    try:
        with MavClient(("127.0.0.1", listen)) as c:
            c.heartbeat()
            assert c.wait("HEARTBEAT", 5.0).autopilot == 12
            assert _control(control, "kill 0") == "ok kill 0"
            c.poll(0.2)
            assert c.poll(0.5) == []
            assert _control(control, "revive 0") == "ok revive 0"
            c.wait("HEARTBEAT", 5.0)
            assert _control(control, "state 0").startswith('ok {"index": 0')
            assert _control(control, "bogus").startswith("error")
        os.kill(proc.pid, sig)
        out, err = proc.communicate(timeout=15)
        assert proc.returncode == 0, err
        assert "stopped after" in out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def test_port_in_use_is_a_clear_error() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        r = run_cli("--udpin", "--listen-base-port", str(port), "--duration", "1")
    assert r.returncode == 2 and "cannot bind" in r.stderr and "Traceback" not in r.stderr


def test_address_not_on_this_machine_exits_2() -> None:
    # 203.0.113.7 is TEST-NET-3 (RFC 5737): bind() fails locally, nothing is sent
    r = run_cli("--bind-host", "203.0.113.7", "--duration", "1")
    assert r.returncode == 2 and "203.0.113.7" in r.stderr and "Traceback" not in r.stderr
