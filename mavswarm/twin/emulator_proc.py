"""The emulator fleet in a child process, so the fleet and the server each get a core.

`ProcessFleet(cfg)` starts `python -m mavswarm.twin.emulator_proc`, hands it the
`FleetConfig` (pickled over stdin) and proxies the fleet API (`endpoint`, `kill`, `revive`,
`cut_link`, `drop_fraction`, `fail_sensor`, `counters`, `state`, `sim_time_s`,
`advance_round`, `stop`) over
the child's stdin/stdout. The child ignores SIGINT/SIGTERM (a Ctrl-C reaches the whole process
group, and the server still has to land the vehicles) and exits when told to or when its
stdin closes (the server died).
"""

from __future__ import annotations

import contextlib
import os
import pickle
import signal
import struct
import subprocess
import sys
import threading

_LEN = struct.Struct(">I")


def _send(fh, obj) -> None:
    data = pickle.dumps(obj)
    fh.write(_LEN.pack(len(data)) + data)
    fh.flush()


def _recv(fh):
    head = fh.read(_LEN.size)
    if len(head) < _LEN.size:
        raise EOFError("emulator process closed its pipe")
    (size,) = _LEN.unpack(head)
    return pickle.loads(fh.read(size))


def spawn_child() -> subprocess.Popen:
    """Start the child process; it imports the emulator, then waits for its config (so a
    caller can spawn it early and do other work while it loads: `ProcessFleet(cfg, proc)`).
    Whoever spawns it and never hands it to a ProcessFleet ends it (`end_child`)."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [p for p in (os.environ.get("PYTHONPATH"), _root()) if p])}
    return subprocess.Popen([sys.executable, "-m", "mavswarm.twin.emulator_proc"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env)


def end_child(proc: subprocess.Popen) -> None:
    """End a spawned child that got no config: closing its stdin ends it."""
    for fh in (proc.stdin, proc.stdout):
        if fh is not None and not fh.closed:
            with contextlib.suppress(OSError):
                fh.close()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


class ProcessFleet:
    """A `sim_backend.fleet.Fleet` running in a child process (same API, proxied); `proc`:
    a child from `spawn_child()` already loading (default: spawn one now)."""

    def __init__(self, cfg, proc: subprocess.Popen | None = None) -> None:
        self.cfg = cfg
        self.proc = proc if proc is not None else spawn_child()
        self._lock = threading.Lock()
        self._endpoints: list[tuple[str, int]] = []
        self._control: tuple[str, int] | None = None

    def start(self) -> ProcessFleet:
        """Send the config, wait until every vehicle socket is bound."""
        _send(self.proc.stdin, self.cfg)
        status, payload = _recv(self.proc.stdout)
        if status != "ok":
            self.stop()
            raise RuntimeError(f"emulator process failed to start: {payload}")
        self._endpoints, self._control = payload
        return self

    def _call(self, name: str, *args):
        with self._lock:
            _send(self.proc.stdin, (name, args))
            status, payload = _recv(self.proc.stdout)
        if status != "ok":
            raise RuntimeError(f"emulator {name}{args}: {payload}")
        return payload

    def endpoint(self, i: int) -> tuple[str, int]:
        """Where vehicle i listens."""
        return self._endpoints[i]

    def kill(self, i: int) -> None:
        self._call("kill", i)

    def revive(self, i: int) -> None:
        self._call("revive", i)

    def cut_link(self, i: int, seconds: float) -> None:
        self._call("cut_link", i, seconds)

    def drop_fraction(self, i: int, p: float) -> None:
        self._call("drop_fraction", i, p)

    def fail_sensor(self, i: int, failed: bool = True) -> None:
        self._call("fail_sensor", i, failed)

    def control_endpoint(self) -> tuple[str, int] | None:
        """Where the coupled fleet takes ADVANCE requests."""
        return self._control

    def advance_round(self) -> float:
        """Coupled lockstep: one round's jump of simulated time (see `Fleet.advance_round`)."""
        return self._call("advance_round")

    @property
    def coupled(self) -> bool:
        """True for the client-coupled lockstep."""
        return self.cfg.coupled

    def counters(self, i: int) -> dict:
        return self._call("counters", i)

    def state(self, i: int) -> dict:
        return self._call("state", i)

    @property
    def sim_time_s(self) -> float:
        """Simulated seconds since the fleet started."""
        return self._call("sim_time_s") if self.proc.poll() is None else float("nan")

    def stop(self) -> None:
        """Stop the child (politely, then by force) and close the pipes (idempotent)."""
        if self.proc.poll() is None:
            try:
                with self._lock:
                    _send(self.proc.stdin, ("stop", ()))
                self.proc.wait(timeout=10)
            except (OSError, subprocess.TimeoutExpired, EOFError):
                self.proc.kill()
                self.proc.wait()
        for fh in (self.proc.stdin, self.proc.stdout):
            if fh is not None and not fh.closed:
                with contextlib.suppress(OSError):
                    fh.close()


def _root() -> str:
    return os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _serve(fleet, fin, fout) -> None:
    while True:
        try:
            name, args = _recv(fin)
        except EOFError:
            return
        if name == "stop":
            return
        try:
            value = fleet.sim_time_s if name == "sim_time_s" else getattr(fleet, name)(*args)
            _send(fout, ("ok", value))
        except Exception as exc:  # report, keep serving
            _send(fout, ("error", repr(exc)))


def main() -> None:
    """Child side: build the fleet from the config on stdin, then serve requests."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    from sim_backend.fleet import Fleet

    fin, fout = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr  # nothing else may write to the protocol pipe
    try:
        cfg = _recv(fin)
        fleet = Fleet(cfg).start()
    except Exception as exc:
        _send(fout, ("error", repr(exc)))
        return
    try:
        _send(fout, ("ok", ([fleet.endpoint(i) for i in range(cfg.count)],
                            fleet.control_endpoint())))
        _serve(fleet, fin, fout)
    finally:
        fleet.stop()


if __name__ == "__main__":
    main()
