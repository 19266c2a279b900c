"""Shared fixtures: a real Dask cluster (scheduler + 2 workers on 127.0.0.1) for sweep tests."""

from collections.abc import Iterator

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
