"""Fixtures that start real servers: a separate redis-server and the service over HTTP."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.servers import RedisServer, Service


@pytest.fixture(scope="session")
def redis_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RedisServer]:
    """One separate redis-server for the session; tests use their own policy names."""
    server = RedisServer(tmp_path_factory.mktemp("redis"))
    server.start()
    yield server
    server.stop()


@pytest.fixture(scope="module")
def embedded_service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    """The service on its embedded Redis (the default a new user gets)."""
    service = Service(tmp_path_factory.mktemp("embedded"))
    service.start()
    yield service
    service.stop()


@pytest.fixture(scope="module")
def external_service(
    tmp_path_factory: pytest.TempPathFactory, redis_server: RedisServer
) -> Iterator[Service]:
    """The service on a separate redis-server given by URL."""
    service = Service(tmp_path_factory.mktemp("external"), redis_url=redis_server.url)
    service.start()
    yield service
    service.stop()


@pytest.fixture(params=["embedded", "external"])
def service(request: pytest.FixtureRequest) -> Service:
    """Each end-to-end test runs against both storage setups."""
    fixture: Service = request.getfixturevalue(f"{request.param}_service")
    return fixture
