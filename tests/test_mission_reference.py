"""The mission reference (docs/mission.md) and spill_search.yaml agree with the schema.

Regenerate the reference after a schema change with
`mavswarm mission --reference --out docs/mission.md`.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from mavswarm.mission import MissionError, parse_mission
from mavswarm.mission_reference import KEYS, flatten, render, schema_keys

ROOT = Path(__file__).resolve().parents[1]
SPILL = ROOT / "missions" / "spill_search.yaml"
# spill_search flies the emulator (connect is commented) under dt (vehicles.link, for bs/d2d
# only, is commented)
ALTERNATIVES = ("vehicles.connect", "vehicles.link")


def test_docs_mission_md_is_generated_from_the_schema() -> None:
    assert (ROOT / "docs" / "mission.md").read_text() == render(), (
        "docs/mission.md differs from the schema: run "
        "`mavswarm mission --reference --out docs/mission.md`")


def test_every_schema_key_is_documented_and_every_entry_is_a_key() -> None:
    keys = {k.path for k in schema_keys()}
    assert keys - set(KEYS) == set(), "schema keys without an entry in mission_reference.KEYS"
    assert set(KEYS) - keys == set(), "KEYS entries that name no schema key"
    assert len(keys) >= 45


def _nest(path: str, value: object) -> dict:
    """{a: {b: value}} from 'a.b'; a `[]` path becomes a one-entry connect list."""
    if "[]" in path:
        head, leaf = path.split("[].")
        entry = {"url": "udpin:127.0.0.1:14540", leaf: value}
        return {"agents": {"count": 1}, **_nest(head, [entry])}
    out: object = value
    for part in reversed(path.split(".")):
        out = {part: out}
    return out  # type: ignore[return-value]


BAD = [(path, v) for path, doc in sorted(KEYS.items()) for v in doc.bad]


@pytest.mark.parametrize("path,value", BAD, ids=[f"{p}={v!r}" for p, v in BAD])
def test_values_the_reference_disallows_are_refused_naming_the_key(path, value) -> None:
    with pytest.raises(MissionError) as exc:
        parse_mission(_nest(path, value))
    msg = str(exc.value)
    assert path.replace("[]", "") in msg or path.replace("[]", "[0]") in msg, msg


def test_the_reference_defaults_are_accepted() -> None:
    for path in ("scheme.k", "vehicles.connect[].sysid"):
        parse_mission(_nest(path, None))  # null allowed where the reference says so


def _declared_exceptions(text: str) -> dict[str, object]:
    """The header's "except: key (default X), ..." list of spill_search.yaml."""
    header = " ".join(line.lstrip("# ") for line in text.splitlines() if line.startswith("#"))
    match = re.search(r"except: (.*?)\. ", header)
    assert match, "spill_search.yaml header must list its non-default keys after 'except:'"
    return {k: yaml.safe_load(v) for k, v in re.findall(r"([\w.]+) \(default ([^)]+)\)",
                                                          match.group(1))}


def test_spill_search_shows_every_key_with_its_default() -> None:
    text = SPILL.read_text()
    shown = flatten(yaml.safe_load(text))
    keys = {k.path: k for k in schema_keys() if "[]" not in k.path}
    sections = {k for k in keys if keys[k].type.startswith("section")}
    expected = {k for k in keys if not k.startswith(ALTERNATIVES) and k not in sections}
    assert expected - set(shown) == set(), "keys missing from spill_search.yaml"
    assert set(shown) - set(keys) == set(), "spill_search.yaml has keys the schema lacks"
    assert "# connect:" in text  # the alternative to `emulate` is shown, commented out
    assert "# link: {loss: 0.0, latency_ms: 0.0, jitter_ms: 0.0}" in text  # bs / d2d only
    exceptions = _declared_exceptions(text)
    differ = {k for k in expected if shown[k] != keys[k].default}
    assert differ == set(exceptions), "non-default keys must be exactly those the header names"
    for k, stated in exceptions.items():
        assert stated == keys[k].default, f"{k}: header says default {stated!r}"
    parse_mission(yaml.safe_load(text))


def test_mission_command_checks_a_file_and_never_prints_the_key(tmp_path) -> None:
    key = "ab" * 32
    key_file = tmp_path / "swarm.key"
    key_file.write_text(key + "\n")
    key_file.chmod(0o600)
    path = tmp_path / "m.yaml"
    path.write_text("agents: {count: 3}\nsigning_key_file: swarm.key\n")
    r = subprocess.run([sys.executable, "-m", "mavswarm", "mission", str(path)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "agents.count" in r.stdout and "swarm.key" in r.stdout
    assert key not in r.stdout + r.stderr
    assert re.search(r"valid, \d+ of \d+ keys set", r.stdout)
    path.write_text("agents: {count: 0}\n")
    r = subprocess.run([sys.executable, "-m", "mavswarm", "mission", str(path)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "agents.count" in r.stderr


def test_mission_reference_writes_the_file(tmp_path) -> None:
    out = tmp_path / "docs" / "mission.md"
    r = subprocess.run([sys.executable, "-m", "mavswarm", "mission", "--reference", "--out",
                        str(out)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "wrote" in r.stdout
    assert out.read_text() == render()
