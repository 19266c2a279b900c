"""Telemetry log in the standard .tlog format that pymavlink's `mavlogdump.py` reads.

Each record is an 8-byte big-endian count of microseconds since the Unix epoch followed by
one raw MAVLink frame, for both directions of every link.
"""

from __future__ import annotations

import contextlib
import struct
import time
from pathlib import Path

_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Append timestamped raw frames to `path`; `flush()` after each round, `close()` at end.

    A write that fails (a full disk) is recorded once in `error` and logging stops; `flush()`
    then raises it, so the round loop fails (and the vehicles land) instead of every datagram
    callback raising.
    """

    def __init__(self, path: Path, clock=time.time) -> None:
        self.path = Path(path)
        self._clock = clock
        self._fh = open(self.path, "wb", buffering=1 << 20)  # noqa: SIM115 - owned, closed by close()
        self.frames = 0
        self.error: OSError | None = None

    def write(self, frame: bytes, stamp_s: float | None = None) -> None:
        """Write one frame stamped `stamp_s` (Unix seconds; now when None)."""
        if self._fh.closed or self.error is not None:
            return
        t = self._clock() if stamp_s is None else stamp_s
        try:
            self._fh.write(_STAMP.pack(int(t * 1e6)) + frame)
        except OSError as exc:
            self._fail(exc)
            return
        self.frames += 1

    def _fail(self, exc: OSError) -> None:
        self.error = exc
        with contextlib.suppress(OSError):
            self._fh.close()

    def on_frame(self, _direction: str, frame: bytes) -> None:
        """`Link.on_frame` hook: log every accepted frame as it passes."""
        self.write(frame)

    def flush(self) -> None:
        """Push buffered records to the OS; raises the OSError of a failed write."""
        if self.error is None and not self._fh.closed:
            try:
                self._fh.flush()
            except OSError as exc:
                self._fail(exc)
        if self.error is not None:
            raise self.error

    def close(self) -> None:
        """Flush and close; further writes are ignored (a failure is kept in `error`)."""
        if not self._fh.closed:
            try:
                self._fh.flush()
            except OSError as exc:
                self.error = self.error or exc
            with contextlib.suppress(OSError):
                self._fh.close()


def read_tlog(path: Path) -> list[tuple[float, bytes]]:
    """Split a .tlog into (unix_seconds, raw_frame) records (for tests and tools)."""
    data = Path(path).read_bytes()
    out = []
    i = 0
    while i + 8 + 3 <= len(data):
        (us,) = _STAMP.unpack_from(data, i)
        j = i + 8
        magic = data[j]
        if magic == 0xFD:
            size = 12 + data[j + 1] + (13 if data[j + 2] & 1 else 0)
        elif magic == 0xFE:
            size = 8 + data[j + 1]
        else:
            raise ValueError(f"bad tlog record at byte {i}")
        out.append((us / 1e6, data[j : j + size]))
        i = j + size
    return out
