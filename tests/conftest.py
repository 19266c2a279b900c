"""Shared fixtures and helpers: a real Dask cluster (scheduler + 2 workers on 127.0.0.1) for
sweep tests, free loopback ports, the emulated-fleet mission the live twin tests fly, and
readers of a run folder."""

from __future__ import annotations

import csv
import json
import socket
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.dask_cluster import DaskCluster


@pytest.fixture(scope="session")
def dask_cluster(tmp_path_factory) -> Iterator[DaskCluster]:
    """`dask scheduler` + two `dask worker` processes, stopped by pid at the end."""
    cluster = DaskCluster(tmp_path_factory.mktemp("dask"))
    try:
        yield cluster.start(2)
    finally:
        cluster.stop()


def free_ports(k: int) -> list[int]:
    """`k` distinct UDP ports free on 127.0.0.1 right now (bound together, then released)."""
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(k)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def free_port() -> int:
    """One UDP port free on 127.0.0.1 right now."""
    return free_ports(1)[0]


def mission_dict(n: int, **extra) -> dict:
    """A small live mission on `n` emulated vehicles (lockstep, low layers, short timeouts);
    `extra` replaces top-level keys, and a dict value is merged into a dict section."""
    data = {
        "name": "twin-test", "seed": 2, "rounds": 100, "agents": {"count": n},
        "metrics": {"stop_at_fraction": False},
        "flight": {"takeoff_alt_m": 4.0, "altitude_step_m": 1.0, "round_timeout_s": 5.0,
                   "heartbeat_timeout_s": 1.5, "connect_timeout_s": 5.0},
        "vehicles": {"emulate": {"speed_factor": 30.0, "lockstep": True}},
    }
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(data.get(key), dict) and key != "vehicles":
            data[key] = {**data[key], **value}
        else:
            data[key] = value
    return data


def summary(out: Path) -> dict:
    """The run folder's summary.json."""
    return json.loads((Path(out) / "summary.json").read_text())


def rounds_csv(out: Path) -> list[dict]:
    """The run folder's rounds.csv rows."""
    with open(Path(out) / "rounds.csv") as fh:
        return list(csv.DictReader(fh))
