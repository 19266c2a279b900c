"""A real Dask cluster on 127.0.0.1 from Dask's own CLI: `dask scheduler` + `dask worker`s,
each a process started and stopped by pid, with bounded waits."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

DASK = [sys.executable, "-m", "dask"]
START_TIMEOUT_S = 90.0


@dataclass
class DaskCluster:
    """A scheduler and its workers; `stop()` ends every process it started."""

    folder: Path
    address: str = ""
    scheduler: subprocess.Popen | None = None
    workers: dict[str, subprocess.Popen] = field(default_factory=dict)

    def start(self, n_workers: int = 2) -> DaskCluster:
        """Start the scheduler (random port) and `n_workers` single-threaded workers."""
        info = self.folder / "scheduler.json"
        self.scheduler = _popen([*DASK, "scheduler", "--host", "127.0.0.1", "--port", "0",
                                 "--no-dashboard", "--scheduler-file", str(info),
                                 "--idle-timeout", "900"], self.folder / "scheduler.log")
        deadline = time.monotonic() + START_TIMEOUT_S
        while not info.exists() or not info.read_text().strip():
            if self.scheduler.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError("dask scheduler did not start: "
                                   + (self.folder / "scheduler.log").read_text()[-2000:])
            time.sleep(0.1)
        self.address = json.loads(info.read_text())["address"]
        for i in range(n_workers):
            self.add_worker(f"w{i}")
        self.wait_for_workers(n_workers)
        return self

    def add_worker(self, name: str) -> subprocess.Popen:
        """Start one `dask worker` (no nanny: its pid is the worker process itself)."""
        p = _popen([*DASK, "worker", self.address, "--name", name, "--nthreads", "1",
                    "--no-nanny", "--no-dashboard", "--host", "127.0.0.1",
                    "--death-timeout", "60"], self.folder / f"{name}.log")
        self.workers[name] = p
        return p

    def wait_for_workers(self, n: int) -> None:
        """Block until the scheduler has `n` workers (bounded)."""
        from distributed import Client

        with Client(self.address, timeout="30s") as c:
            c.wait_for_workers(n, timeout=START_TIMEOUT_S)

    def stop_worker(self, name: str) -> None:
        """Stop one worker by pid."""
        _stop(self.workers.pop(name))

    def stop(self) -> None:
        """Stop all workers, then the scheduler, by pid."""
        for name in list(self.workers):
            self.stop_worker(name)
        if self.scheduler is not None:
            _stop(self.scheduler)
            self.scheduler = None


def _popen(cmd: list[str], log: Path) -> subprocess.Popen:
    with log.open("w") as f:
        return subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, env={**os.environ,
                                                               "PYTHONUNBUFFERED": "1"})


def _stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(timeout=15)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=15)
