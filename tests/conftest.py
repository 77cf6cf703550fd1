"""The suite's tiers, and the fixtures that start real servers: a separate redis-server, a Redis
Cluster, and the service over HTTP.

Tests are grouped by what they need, and each group is a marker (``pytest -m core``):

- ``core`` (``tests/core``, and the library's doctests): the library alone, no server;
- ``service`` (``tests/service``): the service over HTTP, or its store on a real Redis;
- ``e2e`` (``tests/e2e``): several processes at once: a cluster, kills and restarts,
  deployment files, load tests;
- ``deep`` (``tests/deep``): the torch algorithms (``[deep]`` extra).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.servers import REPO, RedisCluster, RedisServer, Service, running

TIERS = ("core", "service", "e2e", "deep")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        parts = Path(item.path).relative_to(REPO).parts
        tier = parts[1] if parts[0] == "tests" else "core"  # sdm_core's doctests
        if tier in TIERS:
            item.add_marker(tier)


@pytest.fixture(scope="session")
def redis_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RedisServer]:
    """One separate redis-server for the session; tests use their own policy names."""
    server = RedisServer(tmp_path_factory.mktemp("redis"))
    with running(server):
        yield server


@pytest.fixture(scope="module")
def embedded_service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    """The service on its embedded Redis (the default a new user gets)."""
    service = Service(tmp_path_factory.mktemp("embedded"))
    with running(service):
        yield service


@pytest.fixture(scope="module")
def external_service(
    tmp_path_factory: pytest.TempPathFactory, redis_server: RedisServer
) -> Iterator[Service]:
    """The service on a separate redis-server given by URL."""
    service = Service(tmp_path_factory.mktemp("external"), redis_url=redis_server.url)
    with running(service):
        yield service


@pytest.fixture(params=["embedded", "external"])
def service(request: pytest.FixtureRequest) -> Service:
    """Each end-to-end test runs against both storage setups."""
    fixture: Service = request.getfixturevalue(f"{request.param}_service")
    return fixture


@pytest.fixture(scope="session")
def redis_cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RedisCluster]:
    """One three-primary Redis Cluster for the session; tests use their own policy names."""
    cluster = RedisCluster(tmp_path_factory.mktemp("cluster"))
    with running(cluster):
        yield cluster


@pytest.fixture(scope="module")
def cluster_service(
    tmp_path_factory: pytest.TempPathFactory, redis_cluster: RedisCluster
) -> Iterator[Service]:
    """The service, two workers, on the Redis Cluster (``SDM_REDIS_CLUSTER``, any node's URL).

    The Redis timeout is long so that on a loaded machine every request gets its answer: a
    timed-out write answers 503 though it may have been applied, which would leave a client's
    record of what was accepted ambiguous.
    """
    service = Service(
        tmp_path_factory.mktemp("on-cluster"),
        redis_url=redis_cluster.url,
        workers=2,
        env={"SDM_REDIS_CLUSTER": "true", "SDM_REDIS_TIMEOUT_SECONDS": "5"},
    )
    with running(service):
        yield service
