"""Read a small YAML file that may be hostile, fast and with short errors.

Accepted: a regular file (no FIFO, device or directory) of at most `MAX_BYTES`, UTF-8 text,
nesting at most `MAX_DEPTH` levels, at most `MAX_NODES` values and keys, mapping keys that
are plain strings, each key once.
Refused: aliases and merge keys (a 265-byte alias bomb expands to gigabytes). Every error is
an `InputFileError` of a few hundred characters at most; values are cut by `short()`.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

import yaml

MAX_BYTES = 1 << 20
MAX_DEPTH = 64
MAX_NODES = 20_000  # a mission has ~100; parsing costs ~20-80 us per node
MAX_MESSAGE = 300
_STR_TAG = "tag:yaml.org,2002:str"
_MERGE_TAG = "tag:yaml.org,2002:merge"
_Base = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml when present (fast)


class InputFileError(ValueError):
    """A file that cannot be used; the message names the file (and line) and is short."""

    def __init__(self, message: str) -> None:
        super().__init__(cut(message, MAX_MESSAGE))


def short(value: object, limit: int = 40) -> str:
    """repr(value) cut to `limit` characters (errors never echo a whole value)."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def cut(text: str, limit: int) -> str:
    """`text` cut to `limit` characters, marking the cut."""
    return text if len(text) <= limit else text[: limit - 16] + " ...(cut)"


def read_small_file(path: str | Path, limit: int = MAX_BYTES, private: bool = False) -> bytes:
    """The bytes of regular file `path` (at most `limit`); never blocks on a FIFO. `private`:
    refuse a file that its group or others may read or write (a secret)."""
    flags = os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOCTTY", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)
    except OSError as exc:
        raise InputFileError(f"{cut(str(path), 200)}: cannot read ({exc.strerror})") from None
    except ValueError:  # an embedded NUL
        raise InputFileError(f"{short(str(path))}: not a usable file name") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise InputFileError(f"{path}: not a regular file ({_kind(st.st_mode)})")
        if st.st_size > limit:
            raise InputFileError(f"{path}: {st.st_size} bytes, more than the {limit} allowed")
        if private and st.st_mode & 0o077:
            raise InputFileError(f"{path}: mode {stat.S_IMODE(st.st_mode):04o} lets group or "
                                 f"others read or write this secret (chmod 600 {path})")
        chunks, size = [], 0
        while size <= limit:
            chunk = os.read(fd, limit + 1 - size)
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
        if size > limit:
            raise InputFileError(f"{path}: more than the {limit} bytes allowed")
        return b"".join(chunks)
    except OSError as exc:
        raise InputFileError(f"{path}: cannot read ({exc.strerror})") from None
    finally:
        os.close(fd)


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a plain file"


class _StrictLoader(_Base):  # type: ignore[misc, valid-type]
    """SafeLoader whose mappings take string keys only, each once, and no merge keys."""

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen: set[str] = set()
            for key, _ in node.value:
                where = f"line {key.start_mark.line + 1}"
                if key.tag == _MERGE_TAG:
                    raise InputFileError(f"{where}: merge keys (<<) are not accepted")
                if not isinstance(key, yaml.ScalarNode) or key.tag != _STR_TAG:
                    shown = key.value if isinstance(key, yaml.ScalarNode) else "a collection"
                    raise InputFileError(f"{where}: mapping keys must be strings, got "
                                         f"{short(shown)} (quote it)")
                if key.value in seen:
                    raise InputFileError(f"{where}: duplicate key {short(key.value)}")
                seen.add(key.value)
        return super().construct_mapping(node, deep=deep)



def _prescan(text: str, max_nodes: int) -> None:
    """Refuse aliases, nesting deeper than MAX_DEPTH and more than `max_nodes` nodes before
    anything is built."""
    depth = 0
    for n, event in enumerate(yaml.parse(text, Loader=_Base)):
        if n > max_nodes:
            raise InputFileError(f"line {event.start_mark.line + 1}: more than {max_nodes} "
                                 "YAML nodes")
        if isinstance(event, yaml.AliasEvent):
            raise InputFileError(f"line {event.start_mark.line + 1}: YAML aliases "
                                 f"(*{cut(str(event.anchor), 40)}) are not accepted")
        if isinstance(event, yaml.CollectionStartEvent):
            depth += 1
            if depth > MAX_DEPTH:
                raise InputFileError(f"line {event.start_mark.line + 1}: nested more than "
                                     f"{MAX_DEPTH} levels deep")
        elif isinstance(event, yaml.CollectionEndEvent):
            depth -= 1


def _yaml_reason(exc: yaml.YAMLError) -> str:
    if isinstance(exc, yaml.MarkedYAMLError) and exc.problem:
        mark = exc.problem_mark
        at = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
        return f"{cut(exc.problem, 120)}{at}"
    return cut(" ".join(str(exc).split()), 160)


def parse_yaml_text(text: str, max_nodes: int = MAX_NODES) -> object:
    """YAML text to plain data under the rules of this module; InputFileError names the line."""
    try:
        _prescan(text, max_nodes)
        return yaml.load(text, Loader=_StrictLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        raise InputFileError(f"not valid YAML: {_yaml_reason(exc)}") from None
    except (ValueError, RecursionError, OverflowError) as exc:
        if isinstance(exc, InputFileError):
            raise
        raise InputFileError(f"not usable YAML: {cut(str(exc), 120)}") from None


def load_yaml_file(path: str | Path, limit: int = MAX_BYTES, max_nodes: int = MAX_NODES) -> object:
    """Read and parse YAML file `path` safely; every error names the file."""
    raw = read_small_file(path, limit)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputFileError(f"{path}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at offset "
                             f"{exc.start})") from None
    try:
        return parse_yaml_text(text, max_nodes)
    except InputFileError as exc:
        raise InputFileError(f"{path}: {exc}") from None
