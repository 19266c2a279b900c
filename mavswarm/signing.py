"""MAVLink 2 message signing on a pymavlink codec, shared by the twin server and the emulator,
and the key itself: read from a private file or an environment variable, known elsewhere only
by its fingerprint (the key is never written to a result, a log or an error message)."""

from __future__ import annotations

import hashlib
import ipaddress
import os
import re
import time
from dataclasses import InitVar, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from pymavlink.dialects.v20 import common as mavlink2

SIGNING_EPOCH_S = 1420070400  # signing timestamps count 10 us units since 2015-01-01 UTC


def enable_signing(mav: mavlink2.MAVLink, key: bytes, link_id: int = 0,
                   accept_unsigned: bool = False) -> None:
    """Sign everything `mav` sends with the 32-byte `key`; unsigned input is rejected unless
    `accept_unsigned` (then the caller decides per message)."""
    if len(key) != 32:
        raise ValueError(f"signing key must be 32 bytes, got {len(key)}")
    s = mav.signing
    s.secret_key = bytes(key)
    s.sign_outgoing = True
    s.link_id = link_id
    s.timestamp = int((time.time() - SIGNING_EPOCH_S) * 100_000)
    s.allow_unsigned_callback = lambda _mav, _msgid: accept_unsigned


KEY_FILE_MAX_BYTES = 4096


@dataclass(frozen=True)
class SigningKey:
    """A 32-byte signing key that never shows itself: its fields (and so repr, str, JSON of a
    mission) are a fingerprint and where the key came from; `.secret` gives the bytes."""

    fingerprint: str
    source: str
    key: InitVar[bytes]

    def __post_init__(self, key: bytes) -> None:
        if len(key) != 32:
            raise ValueError(f"signing key must be 32 bytes, got {len(key)}")
        object.__setattr__(self, "_secret", bytes(key))

    @property
    def secret(self) -> bytes:
        """The key itself: hand it to `enable_signing`, never to a file or a message."""
        return self._secret  # type: ignore[attr-defined]

    @classmethod
    def from_bytes(cls, key: bytes, source: str) -> SigningKey:
        """Wrap `key`, recording `source` (a file name or an environment variable name)."""
        return cls(fingerprint(key), source, key)


def fingerprint(key: bytes) -> str:
    """A short public name of `key` (SHA-256, 16 hex digits): safe to log and to compare."""
    return "sha256:" + hashlib.sha256(key).hexdigest()[:16]


def key_from_hex(text: str, where: str) -> bytes:
    """32 bytes from 64 hex digits (surrounding whitespace ignored); the error never echoes."""
    digits = text.strip()
    if re.fullmatch(r"[0-9a-fA-F]{64}", digits) is None:
        raise ValueError(f"{where} must hold 64 hex digits (32 bytes), found {len(digits)} "
                         "characters (not shown)")
    return bytes.fromhex(digits)


def load_key_file(path: str | Path) -> SigningKey:
    """The key in file `path` (64 hex digits): a regular file that only its owner may read or
    write (mode 0600 or 0400), at most 4 KiB. ValueError names the file, never the content."""
    from mavswarm.safe_yaml import read_small_file

    path = Path(path).expanduser()
    raw = read_small_file(path, KEY_FILE_MAX_BYTES, private=True)
    try:
        text = raw.decode("ascii")
    except UnicodeDecodeError:
        text = "?" * len(raw)
    return SigningKey.from_bytes(key_from_hex(text, f"{path}"), f"file {path}")


def load_key_env(name: str) -> SigningKey:
    """The key in environment variable `name` (64 hex digits); ValueError if unset or bad."""
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]{0,127}", name):
        raise ValueError(f"{name[:40]!r} is not an environment variable name")
    value = os.environ.get(name)
    if value is None:
        raise ValueError(f"environment variable {name} is not set")
    return SigningKey.from_bytes(key_from_hex(value, f"${name}"), f"environment ${name}")


def is_loopback_url(url: str) -> bool:
    """True when link URL `url` stays on this machine (loopback host; not a serial radio)."""
    from mavswarm.twin.transport import parse_url

    try:
        ep = parse_url(url)
    except ValueError:
        return False
    if ep.kind == "serial":
        return False
    hosts = [ep.host] + ([ep.peer[0]] if getattr(ep, "peer", None) else [])
    return all(is_loopback_host(h) for h in hosts)


def is_loopback_host(host: str | None) -> bool:
    """True for 127.0.0.0/8, ::1 and localhost (0.0.0.0 binds every interface: False)."""
    if host is None:
        return False
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def unsigned_warning(urls: list[str]) -> str | None:
    """The start-up warning for unsigned links that leave this machine, or None."""
    remote = [u for u in urls if not is_loopback_url(u)]
    if not remote:
        return None
    more = f" and {len(remote) - 3} more" if len(remote) > 3 else ""
    return (f"MAVLink signing is off and {len(remote)} link(s) leave this machine "
            f"({', '.join(remote[:3])}{more}): anyone on that network can forge telemetry "
            "and commands; set signing_key_file (see docs/twin.md, 'Signing')")
