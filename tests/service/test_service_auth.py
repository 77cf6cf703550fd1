"""API keys: admin and client scopes over real HTTP, and no public bind without keys."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.servers import REPO, Service

ADMIN, CLIENT = "adm-9f2c4e7d-5a61b3", "cli-51b0a8e3-7c2d90"


@pytest.fixture(scope="module")
def keyed_service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    service = Service(
        tmp_path_factory.mktemp("keyed"), env={"SDM_API_KEYS": f"admin:{ADMIN},client:{CLIENT}"}
    )
    service.start()
    yield service
    service.stop()


def test_scopes(keyed_service: Service) -> None:
    body = {"name": "home", "algorithm": "ucb", "arms": ["a", "b"]}
    with keyed_service.client() as anonymous:
        refused = anonymous.post("/v1/policies", json=body)
        assert refused.status_code == 401 and refused.json()["title"] == "Unauthorized"
        assert anonymous.get("/v1/policies").status_code == 401
        assert anonymous.post("/v1/policies/home/decide", json={}).status_code == 401
        for route in ("/healthz", "/readyz"):
            assert anonymous.get(route).status_code == 200
        assert anonymous.get("/metrics").status_code == 401  # it names policies and arms
    with keyed_service.client(**{"X-API-Key": "not-a-key"}) as wrong:
        assert wrong.get("/v1/policies").status_code == 401
    with keyed_service.client(**{"X-API-Key": CLIENT}) as client:
        assert client.post("/v1/policies", json=body).status_code == 403
    with keyed_service.client(**{"X-API-Key": ADMIN}) as admin:
        assert admin.post("/v1/policies", json=body).status_code == 201
    with keyed_service.client(**{"X-API-Key": CLIENT}) as client:
        event = client.post("/v1/policies/home/decide", json={}).json()["event_id"]
        reward = client.post("/v1/policies/home/rewards", json={"event_id": event, "reward": 1})
        assert reward.json()["status"] == "accepted"
        assert client.get("/v1/policies/home/stats").status_code == 200
        assert client.get("/v1/policies/home/events").status_code == 403
        assert client.post("/v1/policies/home/reset").status_code == 403
        assert client.delete("/v1/policies/home").status_code == 403
    with keyed_service.client(**{"X-API-Key": ADMIN}) as admin:
        assert len(admin.get("/v1/policies/home/events").text.splitlines()) == 1


def serve(tmp_path: Path, *args: str, keys: str = "") -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "SDM_API_KEYS": keys}
    return subprocess.run(
        [sys.executable, "-m", "sdm_core.cli", "serve", "--data-dir", str(tmp_path), *args],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_no_public_bind_without_keys(tmp_path: Path) -> None:
    result = serve(tmp_path, "--host", "0.0.0.0", "--port", "1")
    assert result.returncode == 2
    assert "refusing to listen on 0.0.0.0 without API keys" in result.stderr


def test_malformed_keys_are_refused(tmp_path: Path) -> None:
    result = serve(tmp_path, "--port", "1", keys="root:abc")
    assert result.returncode == 2
    assert "SDM_API_KEYS" in result.stderr
