"""Faults a production deployment meets: restarts of the service and of Redis, and Redis down.

Each test runs the real service (``sdm serve`` under uvicorn) and, where the fault is Redis's, a
separate persistent redis-server that the test stops and starts on the same port.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx

from app.store.embedded import redis_servers_in
from loadtests.processes import alive
from tests import calls
from tests.calls import reward
from tests.servers import RedisServer, Service

PROBLEM = "application/problem+json"
CONTEXT = [1.0, -0.5, 0.25]


def create_policy(client: httpx.Client, name: str) -> None:
    body = {
        "name": name,
        "algorithm": "linucb",
        "arms": ["a", "b", "c"],
        "context_dim": len(CONTEXT),
        "exploration": 0.1,
        "reward_wait_seconds": 600,
        "default_reward": 0.0,
    }
    response = client.post("/v1/policies", json=body)
    assert response.status_code == 201, response.text


def decide(client: httpx.Client, name: str, event_id: str, context: list[float]) -> dict[str, Any]:
    return calls.decide(client, name, context=context, event_id=event_id)


def learn_something(client: httpx.Client, name: str) -> dict[str, Any]:
    """A LinUCB policy with five rewarded decisions and one awaiting its reward (returned)."""
    create_policy(client, name)
    for i in range(5):
        context = [float(i), 1.0 - i, 0.5 * i]
        decide(client, name, f"seen-{i}", context)
        assert reward(client, name, f"seen-{i}", 1.0 + 0.25 * i) == "accepted"
    time.sleep(0.2)  # past SDM_MODEL_REFRESH_SECONDS (0.05 s): decide with all five learned
    waiting = decide(client, name, "waiting", CONTEXT)
    assert waiting["model_version"] == 5
    return waiting


def snapshot(client: httpx.Client, name: str) -> tuple[dict[str, Any], str]:
    """The policy's stats and its exported event log."""
    stats = client.get(f"/v1/policies/{name}/stats")
    events = client.get(f"/v1/policies/{name}/events")
    assert stats.status_code == events.status_code == 200, (stats.text, events.text)
    return stats.json(), events.text


def assert_state_intact(
    client: httpx.Client, name: str, before: tuple[dict[str, Any], str], waiting: dict[str, Any]
) -> None:
    """Stats and log as ``before``, the model decides as before, the waiting event learns."""
    assert snapshot(client, name) == before
    stats, events = before
    assert (stats["decisions"], stats["pending"], stats["model_version"]) == (6, 1, 5)
    assert [json.loads(line)["event_id"] for line in events.splitlines()] == [
        *(f"seen-{i}" for i in range(5)),
        "waiting",
    ]
    # The learned A_k and b_k are back: on the same context and model version, a new event
    # gets the probabilities the waiting one got.
    again = decide(client, name, "after", CONTEXT)
    assert (again["probabilities"], again["model_version"]) == (
        waiting["probabilities"],
        waiting["model_version"],
    )
    assert reward(client, name, "waiting", 2.0) == "accepted"
    after = client.get(f"/v1/policies/{name}/stats").json()
    assert after["rewards"]["accepted"] == stats["rewards"]["accepted"] + 1
    assert (after["decisions"], after["model_version"]) == (7, 6)


def embedded_redis_pid(data_dir: Path) -> int:
    """The pid of the embedded redis-server (the one redis-server working in the data dir)."""
    (pid,) = redis_servers_in(data_dir.resolve())
    return pid


def stop_with_embedded_redis(service: Service, redis_pid: int | None) -> tuple[float, bool]:
    """Stop ``service`` (SIGTERM; SIGKILL after 20 s): the seconds it took, and whether its
    embedded redis-server outlived it (it is ended if so)."""
    started = time.monotonic()
    service.stop()
    seconds = time.monotonic() - started
    if redis_pid is None or not alive(redis_pid):  # a zombie has exited
        return seconds, False
    os.kill(redis_pid, signal.SIGTERM)  # started for this test: not to be left behind
    return seconds, True


def test_service_restart_keeps_state(tmp_path: Path) -> None:
    data_dir = tmp_path / "service"
    first, redis_pid = Service(data_dir), None
    try:
        first.start()
        redis_pid = embedded_redis_pid(data_dir)
        with first.client() as client:
            waiting = learn_something(client, "home")
            before = snapshot(client, "home")
    finally:
        seconds, outlived = stop_with_embedded_redis(first, redis_pid)
    # SIGTERM (docker stop, systemd) stops the service and its embedded Redis, so the next
    # service reads the data directory instead of finding the old server still running.
    assert seconds < 10, f"sdm serve took {seconds:.1f} s to stop on SIGTERM"
    assert not outlived, "the embedded redis-server outlived sdm serve"

    second, redis_pid = Service(data_dir), None
    try:
        second.start()
        redis_pid = embedded_redis_pid(data_dir)
        with second.client() as client:
            assert_state_intact(client, "home", before, waiting)
    finally:
        stop_with_embedded_redis(second, redis_pid)


def test_sigterm_stops_the_service_promptly(tmp_path: Path) -> None:
    """docker stop, systemd and Kubernetes send SIGTERM, then SIGKILL after a grace period
    (10 s for docker): the service must be gone before, its embedded Redis saved and stopped."""
    # A sweep every millisecond: the sweeper is nearly always inside a Redis call when SIGTERM
    # comes, the moment at which a stop is the hardest to get right.
    service = Service(tmp_path / "service", env={"SDM_SWEEP_INTERVAL_SECONDS": "0.001"})
    redis_pid = None
    try:
        service.start()
        redis_pid = embedded_redis_pid(service.data_dir)
        with service.client() as client:
            create_policy(client, "home")
            decide(client, "home", "one", CONTEXT)
    finally:
        seconds, outlived = stop_with_embedded_redis(service, redis_pid)
    assert seconds < 10, f"sdm serve took {seconds:.1f} s to stop on SIGTERM"
    assert not outlived, "the embedded redis-server outlived sdm serve"


def recovered(client: httpx.Client, name: str, timeout: float = 5.0) -> float:
    """Seconds until the service answers for ``name`` again (Redis is back; no restart)."""
    started = time.monotonic()
    while time.monotonic() - started < timeout:
        if client.get(f"/v1/policies/{name}/stats").status_code == 200:
            return time.monotonic() - started
        time.sleep(0.1)
    raise AssertionError(f"the service did not recover within {timeout} s of Redis returning")


@contextlib.contextmanager
def external_redis_and_service(directory: Path) -> Iterator[tuple[RedisServer, Service]]:
    """A persistent redis-server and the service on it; both stopped at the end, even if a
    start failed (``running`` stops only what started)."""
    redis_server = RedisServer(directory / "redis", persistent=True)
    try:
        redis_server.start()
        # Made once Redis holds its port: free_port() could otherwise give both the same one.
        service = Service(directory / "service", redis_url=redis_server.url)
        try:
            service.start()
            yield redis_server, service
        finally:
            service.stop()
    finally:
        redis_server.stop()


def test_redis_restart_keeps_state(tmp_path: Path) -> None:
    with (
        external_redis_and_service(tmp_path) as (redis_server, service),
        service.client() as client,
    ):
        waiting = learn_something(client, "home")
        before = snapshot(client, "home")
        redis_server.stop()
        redis_server.start()  # the same port and data directory
        recovered(client, "home")
        assert_state_intact(client, "home", before, waiting)


def assert_unavailable(response: httpx.Response, elapsed: float) -> None:
    """A fast 503 problem document telling the client when to retry."""
    assert response.status_code == 503, response.text
    assert elapsed < 2.0, f"{response.request.method} {response.request.url} took {elapsed:.2f} s"
    assert int(response.headers["retry-after"]) >= 1
    assert response.headers["content-type"].startswith(PROBLEM)
    body = response.json()
    assert body["status"] == 503 and body["title"] and body["detail"]


def test_redis_down_fast_503_nothing_written_then_recovery(tmp_path: Path) -> None:
    with (
        external_redis_and_service(tmp_path) as (redis_server, service),
        service.client() as client,
    ):
        waiting = learn_something(client, "home")
        before = snapshot(client, "home")
        redis_server.stop()

        attempts = [
            ("POST", "/v1/policies/home/decide", {"context": CONTEXT, "event_id": "in-outage"}),
            ("POST", "/v1/policies/home/rewards", {"event_id": "waiting", "reward": 9.0}),
            ("POST", "/v1/policies/home/rewards", {"event_id": "seen-0", "reward": 9.0}),
            ("POST", "/v1/policies", {"name": "born-in-outage", "algorithm": "ucb", "arms": ["a"]}),
            ("GET", "/v1/policies/home/stats", None),
            ("GET", "/v1/policies/home/events", None),
            ("GET", "/v1/policies", None),
        ]
        for _ in range(2):  # with connections from before the outage in the pool, then none
            for method, path, body in attempts:
                started = time.monotonic()
                response = client.request(method, path, json=body)
                assert_unavailable(response, time.monotonic() - started)
        assert client.get("/healthz").status_code == 200  # alive: do not restart it
        started = time.monotonic()
        not_ready = client.get("/readyz")
        assert_unavailable(not_ready, time.monotonic() - started)

        redis_server.start()
        seconds = recovered(client, "home")
        assert client.get("/readyz").status_code == 200
        print(f"answering again {seconds:.2f} s after Redis returned")
        # Nothing of the failed requests was written: same stats (no decision, no reward, no
        # unknown-event count), same log, no policy created; the waiting event still learns.
        assert_state_intact(client, "home", before, waiting)
        assert "in-outage" not in client.get("/v1/policies/home/events").text
        assert client.get("/v1/policies/born-in-outage").status_code == 404
        assert [policy["name"] for policy in client.get("/v1/policies").json()] == ["home"]
        assert reward(client, "home", "seen-0", 9.0) == "duplicate"
        decide(client, "home", "in-outage", CONTEXT)
        assert client.get("/v1/policies/home/stats").json()["decisions"] == 8  # a new one
