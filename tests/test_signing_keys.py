"""The signing key stays secret: it comes from a private file or an environment variable, is
known everywhere else by its fingerprint, and no file a run writes, nor its stdout/stderr,
holds it. Unsigned links that leave the machine get a warning at start-up."""

from __future__ import annotations

import dataclasses
import json
import os
import secrets
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from mavswarm.mission import MissionError, mission_from_mapping
from mavswarm.signing import SigningKey, fingerprint, load_key_env, load_key_file, unsigned_warning
from tests.conftest import free_port

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.timeout(180)


def key_file(folder: Path, key: bytes, mode: int = 0o600, name: str = "swarm.key") -> Path:
    path = folder / name
    path.write_text(key.hex() + "\n")
    path.chmod(mode)
    return path


def forms(key: bytes) -> list[bytes]:
    """Every way the key could show up in a file: hex both cases, raw, and halves of the hex."""
    h = key.hex()
    return [h.encode(), h.upper().encode(), key, h[:32].encode(), h[32:].encode()]


def assert_no_key(blob: bytes, key: bytes, where: str) -> None:
    for form in forms(key):
        assert form not in blob, f"the key leaked into {where}"


def test_key_object_shows_only_its_fingerprint(tmp_path):
    key = secrets.token_bytes(32)
    k = load_key_file(key_file(tmp_path, key))
    assert k.secret == key and k.fingerprint == fingerprint(key)
    for text in (repr(k), str(k), json.dumps(dataclasses.asdict(k))):
        assert key.hex() not in text and k.fingerprint in text
    m = mission_from_mapping({"signing_key_file": "swarm.key"}, base_dir=tmp_path)
    assert m.signing == k and key.hex() not in repr(m)
    assert key.hex() not in json.dumps(dataclasses.asdict(m))


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604, 0o660, 0o602])
def test_key_file_others_may_read_or_write_is_refused(tmp_path, mode):
    key = secrets.token_bytes(32)
    path = key_file(tmp_path, key, mode)
    with pytest.raises(MissionError, match=r"signing_key_file: .*chmod 600") as err:
        mission_from_mapping({"signing_key_file": str(path)})
    assert_no_key(str(err.value).encode(), key, "the error")


@pytest.mark.parametrize("content", ["1" * 63, "1" * 65, "zz" * 32, "1" * 64 + " extra"])
def test_bad_key_content_is_never_echoed(tmp_path, content):
    path = tmp_path / "bad.key"
    path.write_text(content)
    path.chmod(0o600)
    with pytest.raises(ValueError) as err:
        load_key_file(path)
    assert content[:20] not in str(err.value) and "64 hex digits" in str(err.value)
    os.environ["MAVSWARM_TEST_KEY_8"] = content
    try:
        with pytest.raises(ValueError) as err:
            load_key_env("MAVSWARM_TEST_KEY_8")
        assert content[:20] not in str(err.value)
    finally:
        del os.environ["MAVSWARM_TEST_KEY_8"]


def test_key_file_must_be_a_regular_file(tmp_path):
    fifo = tmp_path / "fifo.key"
    os.mkfifo(fifo, 0o600)
    with pytest.raises(ValueError, match="not a regular file"):
        load_key_file(fifo)  # returns at once: never blocks on the FIFO


def test_unsigned_warning_only_for_links_that_leave_the_machine():
    assert unsigned_warning(["udpout:127.0.0.1:14540", "udpin:127.0.0.5:1",
                             "udpin:localhost:14550"]) is None
    for url in ("udpin:0.0.0.0:14550", "udpout:192.168.1.5:14540", "/dev/ttyUSB0,57600",
                "udpin:127.0.0.1:14550?peer=10.0.0.2:14550"):
        w = unsigned_warning(["udpout:127.0.0.1:1", url])
        assert w is not None and url in w and "signing" in w


def _all_files(out: Path) -> list[Path]:
    return [p for p in out.rglob("*") if p.is_file()]


@pytest.mark.timeout(240)
def test_live_run_never_writes_the_key(tmp_path):
    key = secrets.token_bytes(32)
    kf = key_file(tmp_path, key)
    mission = tmp_path / "signed.yaml"
    mission.write_text("name: signed\nseed: 3\nrounds: 3\nagents: {count: 2}\n"
                       "metrics: {stop_at_fraction: false}\n"
                       "flight: {takeoff_alt_m: 4.0, altitude_step_m: 1.0}\n"
                       "vehicles: {emulate: {speed_factor: 30.0, lockstep: true}}\n"
                       f"signing_key_file: {kf.name}\n")  # relative to the mission's folder
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "mavswarm", "run", str(mission), "--out",
                        str(out)], capture_output=True, cwd=ROOT, timeout=220)
    assert r.returncode == 0, r.stderr.decode()[-2000:]
    files = _all_files(out)
    assert {"summary.json", "rounds.csv", "mission.tlog"} <= {p.name for p in files}
    for p in files:
        assert_no_key(p.read_bytes(), key, str(p))
    assert_no_key(r.stdout + r.stderr, key, "stdout/stderr")
    assert b"signing is off" not in r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mission"]["signing"]["fingerprint"] == fingerprint(key)
    assert os.stat(out / "summary.json").st_size > 1000


def test_offline_run_with_key_from_the_environment_never_writes_it(tmp_path):
    key = secrets.token_bytes(32)
    mission = tmp_path / "env.yaml"
    mission.write_text("rounds: 10\nruns: 2\nagents: {count: 5}\n"
                       "signing_key_env: MAVSWARM_TEST_SIGNING_KEY\n")
    out = tmp_path / "out"
    env = {**os.environ, "MAVSWARM_TEST_SIGNING_KEY": key.hex()}
    r = subprocess.run([sys.executable, "-m", "mavswarm", "simulate", str(mission), "--out",
                        str(out), "--quiet"], capture_output=True, cwd=ROOT, timeout=120, env=env)
    assert r.returncode == 0, r.stderr
    for p in _all_files(out):
        assert_no_key(p.read_bytes(), key, str(p))
    assert_no_key(r.stdout + r.stderr, key, "stdout/stderr")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mission"]["signing"] == {"fingerprint": fingerprint(key),
                                             "source": "environment $MAVSWARM_TEST_SIGNING_KEY"}


def emulate(*argv: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mavswarm", "emulate", *argv],
                          capture_output=True, cwd=ROOT, timeout=60, env=env)


def test_emulate_takes_the_key_from_a_file_or_the_environment(tmp_path):
    key = secrets.token_bytes(32)
    kf = key_file(tmp_path, key)
    r = emulate("--udpin", "--listen-base-port", str(free_port()), "--duration", "0.5",
                "--signing-key-file", str(kf))
    assert r.returncode == 0, r.stderr
    assert fingerprint(key).encode() in r.stdout
    assert_no_key(r.stdout + r.stderr, key, "emulate output")
    env = {**os.environ, "MAVSWARM_TEST_EMU_KEY": key.hex()}
    r = emulate("--udpin", "--listen-base-port", str(free_port()), "--duration", "0.5",
                "--signing-key-env", "MAVSWARM_TEST_EMU_KEY", env=env)
    assert r.returncode == 0 and fingerprint(key).encode() in r.stdout
    kf.chmod(0o644)
    r = emulate("--duration", "0.5", "--signing-key-file", str(kf))
    assert r.returncode == 2 and str(kf).encode() in r.stderr and b"chmod 600" in r.stderr
    assert_no_key(r.stdout + r.stderr, key, "emulate error")


def test_emulate_warns_when_unsigned_and_reachable_from_the_network():
    r = emulate("--udpin", "--bind-host", "0.0.0.0", "--listen-base-port", str(free_port()),
                "--duration", "0.5")
    assert r.returncode == 0, r.stderr
    assert b"warning: MAVLink signing is off" in r.stderr
    r = emulate("--udpin", "--listen-base-port", str(free_port()), "--duration", "0.5")
    assert r.returncode == 0 and b"signing is off" not in r.stderr


def test_run_warns_at_start_up_when_a_remote_link_is_unsigned(tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    mission = tmp_path / "remote.yaml"
    # udpin on every interface: the server only listens (sends nothing), nobody answers
    mission.write_text(f"agents: {{count: 1}}\nvehicles: {{connect: ['udpin:0.0.0.0:{port}']}}\n"
                       "flight: {connect_timeout_s: 1.0}\n")
    r = subprocess.run([sys.executable, "-m", "mavswarm", "run", str(mission), "--out",
                        str(tmp_path / "out"), "--quiet"], capture_output=True, text=True,
                       cwd=ROOT, timeout=60)
    assert r.returncode == 2 and "never answered" in r.stderr
    assert "warning: MAVLink signing is off" in r.stderr and "udpin:0.0.0.0" in r.stderr


def test_signing_key_object_requires_32_bytes():
    with pytest.raises(ValueError):
        SigningKey.from_bytes(b"short", "test")
