"""Hostile mission files: each exits 2, quickly, with a short message naming the file and the
key (or the reason), and writes nothing. The reviewer's table, plus every float, int and
string key of the schema fed NaN, infinities, absurd magnitudes and junk."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import types
import typing
from pathlib import Path

import pytest

from mavswarm.cli import main
from mavswarm.mission import Mission, load_mission, mission_from_mapping
from mavswarm.schema import MissionError

ROOT = Path(__file__).resolve().parents[1]
MAX_MESSAGE = 400  # a whole error line, file name included
pytestmark = pytest.mark.timeout(60)


def _bomb(levels: int) -> str:
    """The classic 'billion laughs': 9**levels strings from a few hundred bytes."""
    lines = ['l0: &l0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for i in range(1, levels + 1):
        lines.append(f"l{i}: &l{i} [" + ", ".join([f"*l{i - 1}"] * 9) + "]")
    return "\n".join(lines) + "\n"


TABLE: dict[str, tuple[bytes | str, str]] = {
    "binary": (bytes(range(256)) * 4, "not UTF-8"),
    "latin-1": ("name: caf\xe9\n".encode("latin-1"), "not UTF-8"),
    "NUL byte": (b"rounds: 3\x00\n", "not valid YAML"),
    "over 1 MiB": (b"# padding\n" * 110_000, "bytes"),
    "2000 nested lists": ("a: " + "[" * 2000 + "]" * 2000 + "\n", "nest"),
    "2000 nested maps": ("{a: " * 2000 + "1" + "}" * 2000 + "\n", "nest"),
    "int key": ("1: 2\nfoo: 3\n", "keys must be strings"),
    "bool key": ("on: 1\n", "keys must be strings"),
    "null key": ("agents: {~: 3}\n", "keys must be strings"),
    "duplicate key": ("rounds: 3\nrounds: 4\n", "duplicate key 'rounds'"),
    "duplicate nested key": ("pso: {c1: 1.0, c1: 2.0}\n", "duplicate key 'c1'"),
    "alias bomb 7 levels": (_bomb(7), "aliases"),
    "alias bomb 9 levels": (_bomb(9), "aliases"),
    "plain alias": ("pso: &p {c1: 1.0}\nscheme: *p\n", "aliases"),
    "merge key": ("pso: {<<: {c1: 1.0}}\n", "merge keys"),
    "100k nodes": ("runs: [" + ",".join(["1"] * 100_000) + "]\n", "YAML nodes"),
    "5000-digit int": ("rounds: " + "9" * 5000 + "\n", "digits"),
    "rounds 1e9": ("rounds: 1000000000\n", "rounds"),
    "runs 1e9": ("runs: 1000000000\n", "runs"),
    "agents 1e7": ("agents: {count: 10000000}\n", "agents.count"),
    "more than memory": ("agents: {count: 1000000}\nruns: 100000\nrounds: 10\n", "available"),
    "sysid 0": ("agents: {count: 1}\nvehicles: {connect: [{url: 'udpin:127.0.0.1:1', sysid: 0}]}\n",
                "vehicles.connect.sysid"),
    "url port 99999": ("agents: {count: 1}\nvehicles: {connect: ['udpin:127.0.0.1:99999']}\n",
                       "vehicles.connect.url"),
    "bad gcs_forward": ("gcs_forward: 'carrier-pigeon'\n", "gcs_forward"),
    "run-only flight key": ("flight: {takeoff_alt_m: -1}\n", "flight.takeoff_alt_m"),
    "run-only origin": ("origin: {lat_deg: 91}\n", "origin.lat_deg"),
    "run-only emulate": ("vehicles: {emulate: {speed_factor: 0}}\n", "vehicles.emulate"),
    "emulate and connect": ("vehicles: {emulate: {}, connect: ['udpin:127.0.0.1:1']}\n",
                            "vehicles"),
    "timestamp as number": ("rounds: 2001-12-14\n", "rounds"),
    "list for mapping": ("pso: [1, 2]\n", "pso"),
    "mapping for number": ("rounds: {a: 1}\n", "rounds"),
    "inline signing key": ("signing_key: '" + "1" * 63 + "'\n", "signing_key_file"),
    "key file missing": ("signing_key_file: /no/such/key\n", "signing_key_file"),
    "key env unset": ("signing_key_env: MAVSWARM_TEST_NO_SUCH_VAR\n", "signing_key_env"),
    "key env bad name": ("signing_key_env: 'a b; rm -rf /'\n", "signing_key_env"),
    "top level list": ("- 1\n- 2\n", "expected a mapping"),
    "long name": ("name: '" + "x" * 5000 + "'\n", "name"),
}


def run_main(tmp_path: Path, text: bytes | str, capsys) -> tuple[int, str]:
    path = tmp_path / "bad.yaml"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    before = sorted(p.name for p in tmp_path.iterdir())
    code = main(["simulate", str(path), "--out", str(tmp_path / "out"), "--quiet"])
    err = capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written
    return code, err


def assert_bounded(err: str, *needles: str) -> None:
    line = err.strip()
    assert "Traceback" not in err
    assert len(line) <= MAX_MESSAGE, f"{len(line)} characters: {line[:200]}"
    for n in needles:
        assert n in line, line


@pytest.mark.parametrize("case", sorted(TABLE))
def test_hostile_mission_file_exits_2_briefly_writing_nothing(tmp_path, capsys, case):
    text, needle = TABLE[case]
    code, err = run_main(tmp_path, text, capsys)
    assert code == 2, err
    assert_bounded(err, "bad.yaml", needle)


def _leaves(cls: type, prefix: str = "") -> list[tuple[str, type]]:
    """(dotted key, scalar type) of every scalar key of the schema below dataclass `cls`."""
    out = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        tp, key = hints[f.name], f"{prefix}{f.name}"
        if typing.get_origin(tp) in (typing.Union, types.UnionType):
            args = [a for a in typing.get_args(tp) if a is not type(None)]
            tp = args[0]
        if dataclasses.is_dataclass(tp):
            out += _leaves(tp, key + ".")
        elif tp in (int, float, str):
            out.append((key, tp))
    return out


LEAVES = _leaves(Mission)
BAD_VALUES = {float: [".nan", ".inf", "-.inf", "1.0e+400", "1.0e+300", "-1.0e+300"],
              int: [str(10**30), str(-(10**30))],
              str: ["'" + "\\x01" * 3 + "z" * 3000 + "'"]}
CASES = [(key, v) for key, tp in LEAVES for v in BAD_VALUES[tp]
         if not key.startswith("vehicles.connect")]


def _nested(key: str, value: str) -> str:
    parts = key.split(".")
    text = f"{parts[-1]}: {value}"
    for p in reversed(parts[:-1]):
        text = f"{p}: {{{text}}}"
    return text + "\n"


def test_the_generated_cases_cover_the_schema():
    keys = {k for k, _ in LEAVES}
    assert {"pso.c1", "pso.inertia", "map.width_m", "pso.v_max_m", "sensor.sigma_m",
            "metrics.arrival_radius_m", "origin.alt_m", "flight.takeoff_alt_m",
            "vehicles.emulate.speed_factor", "scheme.channel.loss", "agents.count",
            "sensor.plume.q_g_s", "signing_key_file"} <= keys
    assert len(CASES) > 100


@pytest.mark.parametrize("key,value", CASES, ids=[f"{k}={v[:12]}" for k, v in CASES])
def test_every_key_refuses_non_finite_absurd_and_junk_values(tmp_path, capsys, key, value):
    code, err = run_main(tmp_path, _nested(key, value), capsys)
    assert code == 2, err
    head = key.rsplit(".", 1)[0] if key.startswith("vehicles.emulate") else key
    assert_bounded(err, "bad.yaml", head)


def test_summary_never_gets_nan_from_a_mission():
    """NaN used to flow into summary.json; now it stops at the key that holds it."""
    with pytest.raises(MissionError, match=r"^cell 3: pso\.c1: must be a finite number"):
        mission_from_mapping({"pso": {"c1": float("nan")}}, source="cell 3")
    m = mission_from_mapping({"agents": {"count": 7}}, source="cell 4")
    assert m.agents.count == 7


@pytest.mark.parametrize("kind", ["fifo", "dev-zero", "directory", "symlink-to-dev-zero"])
def test_special_files_exit_2_without_hanging(tmp_path, kind):
    path = tmp_path / "mission.yaml"
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "dev-zero":
        path = Path("/dev/zero")
    elif kind == "directory":
        path.mkdir()
    else:
        path.symlink_to("/dev/zero")
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "mavswarm", "simulate", str(path), "--out",
                        str(out), "--quiet"], capture_output=True, text=True, timeout=30, cwd=ROOT)
    assert r.returncode == 2
    assert_bounded(r.stderr, str(path), "not a regular file")
    assert not out.exists()


def test_alias_bomb_in_a_real_process_is_refused_fast(tmp_path):
    path = tmp_path / "bomb.yaml"
    path.write_text(_bomb(9))
    r = subprocess.run([sys.executable, "-m", "mavswarm", "run", str(path), "--out",
                        str(tmp_path / "out"), "--quiet"], capture_output=True, text=True,
                       timeout=30, cwd=ROOT)
    assert r.returncode == 2 and "aliases" in r.stderr and len(r.stderr) < MAX_MESSAGE
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bomb.yaml"]


def test_shipped_missions_still_load():
    for name in ("spill_search.yaml", "px4_sitl.yaml"):
        m = load_mission(ROOT / "missions" / name)
        assert m.signing is None and m.rounds >= 1
