"""Hardening: bad input, hostile clients and odd sizes each get a clear answer and change nothing.

One test per defect found by probing the service (issue 12); each failed before its fix. The
process-level faults (a second service on a data directory, a killed parent, a dead embedded
Redis, workers at start) are in ``test_service_lifecycle.py``.
"""

from __future__ import annotations

import asyncio
import json
import socket
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from app.policy_config import PolicyConfig
from app.store.redis_store import RedisStore
from tests.calls import decide, reward
from tests.servers import RedisServer, Service, running

PROBLEM = "application/problem+json"
ADMIN, CLIENT = "admin-key-hardening-1", "client-key-hardening-1"


def create(client: httpx.Client, **body: Any) -> httpx.Response:
    name = body.pop("name", None) or f"h-{uuid.uuid4().hex[:10]}"
    return client.post(
        "/v1/policies", json={"name": name, "algorithm": "ucb", "arms": ["a", "b"], **body}
    )


def created(client: httpx.Client, **body: Any) -> str:
    response = create(client, **body)
    assert response.status_code == 201, response.text
    return str(response.json()["name"])


def assert_problem(response: httpx.Response, status: int, field: str | None = None) -> None:
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith(PROBLEM), response.headers
    if field is not None:
        assert response.json()["field"] == field, response.json()


def raw_exchange(url: str, head: bytes, body: bytes = b"", timeout: float = 5.0) -> bytes:
    """Send ``head`` (and ``body``) on a new connection; what came back before it closed or
    ``timeout`` passed."""
    host, port = url.removeprefix("http://").split(":")
    with socket.create_connection((host, int(port)), timeout=timeout) as sock:
        sock.sendall(head + body)
        data = b""
        try:
            while b"\r\n\r\n" not in data:
                chunk = sock.recv(65536)
                if not chunk:
                    break
                data += chunk
        except (TimeoutError, ConnectionResetError):
            pass
    return data


@pytest.fixture(scope="module")
def small_bodies(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    service = Service(tmp_path_factory.mktemp("small"), env={"SDM_MAX_BODY_BYTES": "2048"})
    with running(service):
        yield service


@pytest.fixture(scope="module")
def keyed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    service = Service(
        tmp_path_factory.mktemp("keyed"), env={"SDM_API_KEYS": f"admin:{ADMIN},client:{CLIENT}"}
    )
    with running(service):
        yield service


# 1 -------------------------------------------------------------------------------------------


@pytest.mark.parametrize("encoding", [b"chunked", b"Chunked", b"CHUNKED", b"gzip, Chunked"])
def test_a_chunked_body_over_the_limit_is_refused_whatever_the_case(
    small_bodies: Service, encoding: bytes
) -> None:
    chunk = b"x" * 1000
    body = b"".join(b"%x\r\n%s\r\n" % (len(chunk), chunk) for _ in range(5)) + b"0\r\n\r\n"
    head = (
        b"POST /v1/policies HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
        b"Transfer-Encoding: " + encoding + b"\r\n\r\n"
    )
    answer = raw_exchange(small_bodies.url, head, body)
    assert answer.startswith(b"HTTP/1.1 413"), answer[:200]


def test_a_request_without_a_valid_key_is_refused_before_its_body_is_read(keyed: Service) -> None:
    # 500 kB announced (under the body limit), none sent: the answer comes without the body.
    head = (
        b"POST /v1/policies HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
        b"Content-Length: 500000\r\n\r\n"
    )
    answer = raw_exchange(keyed.url, head, timeout=5)
    assert answer.startswith(b"HTTP/1.1 401"), answer[:200]
    with keyed.client(**{"X-API-Key": "not-a-valid-key-at-all"}) as client:
        assert_problem(client.post("/v1/policies", content=b"{}"), 401)


# 5 -------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def own_redis(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RedisServer]:
    server = RedisServer(tmp_path_factory.mktemp("own-redis"))
    with running(server):
        yield server


@pytest.fixture(scope="module")
def on_own_redis(
    tmp_path_factory: pytest.TempPathFactory, own_redis: RedisServer
) -> Iterator[Service]:
    service = Service(tmp_path_factory.mktemp("on-own-redis"), redis_url=own_redis.url)
    with running(service):
        yield service


def test_redis_busy_or_out_of_memory_answers_503_and_readyz_fails_when_full(
    own_redis: RedisServer, on_own_redis: Service
) -> None:
    admin = own_redis.client()
    with on_own_redis.client() as client:
        name = created(client)
        admin.config_set("maxmemory", "1")  # every write refused: OOM
        try:
            refused = client.post(f"/v1/policies/{name}/decide", json={"event_id": "oom-1"})
            assert_problem(refused, 503)
            assert refused.headers["Retry-After"] and refused.json()["event_id"] == "oom-1"
            assert_problem(client.get("/readyz"), 503)
            assert "out of memory" in client.get("/readyz").json()["detail"]
        finally:
            admin.config_set("maxmemory", "0")
        assert client.get("/readyz").status_code == 200
        assert decide(client, name, event_id="oom-1")["event_id"] == "oom-1"

        # A script running past busy-reply-threshold makes Redis answer BUSY to everyone.
        admin.config_set("busy-reply-threshold", "50")
        spin = (
            "local t = redis.call('TIME') "
            "repeat local n = redis.call('TIME') until n[1] - t[1] >= 2"
        )
        busy = threading.Thread(target=lambda: own_redis.client().eval(spin, 0))
        busy.start()
        time.sleep(0.3)
        try:
            refused = client.post(f"/v1/policies/{name}/decide", json={"event_id": "busy-1"})
            assert_problem(refused, 503)
            assert refused.headers["Retry-After"]
        finally:
            busy.join()
            admin.config_set("busy-reply-threshold", "5000")
        assert decide(client, name, event_id="busy-1")["event_id"] == "busy-1"
    admin.close()


# 6 -------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("algorithm", "params"),
    [
        ("ucb", {"reward_scale": float("nan")}),
        ("linucb", {"lam": float("nan")}),
        ("thompson", {"seed": -1}),
        ("thompson", {"seed": 0.5}),
        ("thompson", {"n_draws": 10.5}),
        ("thompson", {"n_draws": 10_000_000}),
        ("etc", {"m": 2.5}),
        ("linucb", {"shared_model": 1}),
    ],
)
def test_bad_hyperparameters_are_refused_and_nothing_is_indexed(
    embedded_service: Service, algorithm: str, params: dict[str, Any]
) -> None:
    name = f"bad-{uuid.uuid4().hex[:8]}"
    extra = {"context_dim": 2} if algorithm == "linucb" else {}
    with embedded_service.client() as client:
        # NaN is not JSON: send it the way a JavaScript or Python client would.
        body = {"name": name, "algorithm": algorithm, "arms": ["a", "b"], "params": params}
        response = client.post(
            "/v1/policies",
            content=json.dumps({**body, **extra}),
            headers={"content-type": "application/json"},
        )
        assert response.status_code == 422, response.text
        assert response.json()["field"] == "params", response.json()
        assert name not in [p["name"] for p in client.get("/v1/policies").json()]
        assert_problem(client.get(f"/v1/policies/{name}"), 404)


# 7 -------------------------------------------------------------------------------------------


def test_contexts_and_rewards_out_of_bounds_are_refused_and_change_nothing(
    embedded_service: Service,
) -> None:
    with embedded_service.client() as client:
        linucb = created(client, algorithm="linucb", context_dim=2, arms=["a", "b"])
        ucb = created(client)
        for context in ([[1.0, 2.0], [3.0]], [1e308, 1.0], [1.0, float("inf")]):
            response = client.post(
                f"/v1/policies/{linucb}/decide",
                content=json.dumps({"context": context}),
                headers={"content-type": "application/json"},
            )
            assert response.status_code == 422, (context, response.text)
        huge = client.post(f"/v1/policies/{linucb}/decide", json={"context": {"n": 10**400}})
        assert huge.status_code == 422, huge.text
        event = decide(client, ucb, event_id="bounded-1")["event_id"]
        for value in (1e308, -1e10):
            response = client.post(
                f"/v1/policies/{ucb}/rewards", json={"event_id": event, "reward": value}
            )
            assert_problem(response, 422)
        stats = client.get(f"/v1/policies/{ucb}/stats").json()
        assert stats["rewards"]["accepted"] == 0 and stats["pending"] == 1
        assert client.get(f"/v1/policies/{linucb}/stats").json()["decisions"] == 0
        assert reward(client, ucb, event, 1e9) == "accepted"  # the bound itself is fine

        # The Personalizer loop's policy learns rewards in [-1, 1], by either route.
        ranked = client.post(
            "/personalizer/v1.0/rank",
            json={"actions": [{"id": "x", "features": [{"k": 1}]}], "eventId": "bounded-p"},
        )
        assert ranked.status_code == 201, ranked.text
        for value in (1e300, 5.0):
            response = client.post(
                "/v1/policies/personalizer/rewards", json={"event_id": "bounded-p", "reward": value}
            )
            assert_problem(response, 422, "reward")
        assert reward(client, "personalizer", "bounded-p", 0.5) == "accepted"


# 8 -------------------------------------------------------------------------------------------


def test_a_deleted_policys_events_never_answer_for_its_successor(embedded_service: Service) -> None:
    with embedded_service.client() as client:
        name = created(client, arms=["old-1", "old-2"])
        decide(client, name, event_id="reused-1")
        decide(client, name, event_id="reused-2")
        assert client.delete(f"/v1/policies/{name}").status_code == 204
        created(client, name=name, arms=["new-1", "new-2"])
        again = decide(client, name, event_id="reused-1")
        assert again["arm"] in ("new-1", "new-2") and again["model_version"] == 0
        assert client.get(f"/v1/policies/{name}/stats").json()["decisions"] == 1  # recorded
        assert reward(client, name, "reused-1", 1.0) == "accepted"
        # An event of the deleted policy that was not decided again is unknown.
        response = client.post(
            f"/v1/policies/{name}/rewards", json={"event_id": "reused-2", "reward": 1.0}
        )
        assert_problem(response, 404, "event_id")


# 9 -------------------------------------------------------------------------------------------


def test_default_rewards_are_learned_after_their_events_expired(tmp_path: Path) -> None:
    # No retention: each event expires at its deadline, before the sweeper (every 0.5 s) comes.
    service = Service(
        tmp_path,
        env={"SDM_EVENT_RETENTION_SECONDS": "0", "SDM_SWEEP_INTERVAL_SECONDS": "0.5"},
    )
    with running(service), service.client() as client:
        name = created(client, reward_wait_seconds=1, default_reward=0.25)
        for i in range(20):
            decide(client, name, event_id=f"never-{i}")

        def settled() -> bool:
            return bool(client.get(f"/v1/policies/{name}/stats").json()["pending"] == 0)

        deadline = time.monotonic() + 20
        while not settled() and time.monotonic() < deadline:
            time.sleep(0.2)
        stats = client.get(f"/v1/policies/{name}/stats").json()
        assert stats["rewards"]["defaulted"] == 20
        assert sum(arm["n"] for arm in stats["arms"].values()) == 20
        assert sum(arm["reward_sum"] for arm in stats["arms"].values()) == pytest.approx(5.0)


# 10 ------------------------------------------------------------------------------------------


def test_models_too_large_to_serve_quickly_are_refused(embedded_service: Service) -> None:
    with embedded_service.client() as client:
        assert_problem(create(client, algorithm="linucb", context_dim=1024), 422, "context_dim")
        many_arms = [f"arm-{k}" for k in range(100)]
        too_big = create(client, algorithm="linucb", arms=many_arms, context_dim=256)
        assert_problem(too_big, 422, "context_dim")  # 100 x 256^2 numbers
        assert "SDM_MAX_MODEL_NUMBERS" in too_big.json()["detail"]
        assert_problem(create(client, algorithm="qlearning", n_states=100_000), 422, "n_states")
        created(client, algorithm="linucb", arms=many_arms, context_dim=128)  # within


# 11 ------------------------------------------------------------------------------------------


def test_idle_policies_cost_the_sweeper_almost_nothing(
    own_redis: RedisServer, tmp_path: Path
) -> None:
    # The sweeper alone: the dashboard's sampler (two reads per policy per round, counted in
    # tests/service/test_dashboard.py) is off here.
    off = {"SDM_TIMESERIES_INTERVAL_SECONDS": "0"}
    service = Service(tmp_path, redis_url=own_redis.url, workers=2, env=off)
    admin = own_redis.client()
    with running(service), service.client() as client:
        names = [created(client, name=f"idle-{i:03d}-{uuid.uuid4().hex[:6]}") for i in range(200)]
        listed = {p["name"] for p in client.get("/v1/policies").json()}
        assert set(names) <= listed
        # The first visit of every new policy may take a few rounds on a busy machine: the
        # cost is measured over 3 s windows (30 sweep rounds of 0.1 s per worker) once idle.
        for _ in range(10):
            admin.config_resetstat()
            time.sleep(3.0)
            calls = sum(stat["calls"] for stat in admin.info("commandstats").values())
            if calls < 400:
                break
    admin.close()
    # Each round: one lock command per worker and one revision read by the holder: ~120 in 3 s.
    # (Before, every worker read the index and ran a script for each policy every round: ~24,000.)
    assert calls < 400, calls


# 13 ------------------------------------------------------------------------------------------


def test_what_a_decision_keeps_is_bounded(on_own_redis: Service, own_redis: RedisServer) -> None:
    admin = own_redis.client()
    with on_own_redis.client() as client:
        name = created(client)
        big = {f"feature-{i}": "v" * 100 for i in range(900)}  # ~100 KB
        assert_problem(
            client.post(f"/v1/policies/{name}/decide", json={"context": big}), 413, "context"
        )
        decide(client, name, event_id="kept-1", context={"country": "fr", "age": 31})
        stored = json.loads(admin.hget(f"sdm:{{{name}}}:ev:kept-1", "decision") or b"{}")
        assert stored["event_id"] == "kept-1" and "context" not in stored  # the log has it
        logged = json.loads(client.get(f"/v1/policies/{name}/events").text.splitlines()[0])
        assert logged["context"] == {"country": "fr", "age": 31}
        assert client.get(f"/v1/policies/{name}/stats").json()["decisions"] == 1
    admin.close()


# 14 ------------------------------------------------------------------------------------------


def test_the_event_export_streams_from_a_position(
    on_own_redis: Service, own_redis: RedisServer
) -> None:
    name = f"long-log-{uuid.uuid4().hex[:6]}"
    config = PolicyConfig(name=name, algorithm="ucb", arms=("a", "b"), reward_wait_seconds=60)

    async def fill() -> float:
        store = RedisStore.from_url(own_redis.url, timeout=5, log_cap=10**6, retention_seconds=60)
        assert await store.create_policy(config)
        middle = 0.0
        for i in range(6000):
            if i == 3000:  # a time between two entries' milliseconds (the stream ids' unit)
                await asyncio.sleep(0.01)
                middle = time.time()
                await asyncio.sleep(0.01)
            await store.record_decision(config, f"e{i}", i % 2, None, {"event_id": f"e{i}"})
            await store.record_reward(name, f"e{i}", 1.0)
        await store.close()
        return middle

    middle = asyncio.run(fill())
    admin = own_redis.client()
    with on_own_redis.client() as client:
        admin.config_resetstat()
        first = client.get(f"/v1/policies/{name}/events", params={"limit": 1})
        assert [json.loads(line)["event_id"] for line in first.text.splitlines()] == ["e0"]
        assert json.loads(first.text)["reward_status"] == "accepted"
        # 12,000 entries: reading them all took 24 XRANGE calls of 1,000; two readers of one
        # chunk each suffice.
        assert admin.info("commandstats")["cmdstat_xrange"]["calls"] <= 4
        later = client.get(f"/v1/policies/{name}/events", params={"since": middle})
        ids = [json.loads(line)["event_id"] for line in later.text.splitlines()]
        assert ids == [f"e{i}" for i in range(3000, 6000)]
    admin.close()


# 15 ------------------------------------------------------------------------------------------


def test_personalizer_inputs_are_bounded_and_its_policy_name_reserved(
    embedded_service: Service,
) -> None:
    with embedded_service.client() as client:
        deep = '{"n": ' * 950 + '{"leaf": 1}' + "}" * 950  # too deep for json.dumps itself
        body = f'{{"contextFeatures": [{deep}], "actions": [{{"id": "a", "features": []}}]}}'
        ranked = client.post(
            "/personalizer/v1.0/rank",
            content=body,
            headers={"content-type": "application/json"},
        )
        assert ranked.status_code == 400, ranked.text
        assert ranked.json()["error"]["code"] == "InvalidRankRequest"
        slots = [{"slotId": f"s{i}", "rewardValue": 1.0} for i in range(25_000)]
        rewarded = client.post(
            "/personalizer/multislot/events/e1/reward",
            params={"api-version": "2022-09-01-preview"},
            json={"reward": slots},
        )
        assert rewarded.status_code == 400, rewarded.text[:300]
        taken = create(client, name="personalizer", algorithm="ucb")
        assert_problem(taken, 409, "name")


def test_a_v1_policy_that_took_the_personalizer_name_earlier_gets_a_clear_error(
    on_own_redis: Service, own_redis: RedisServer
) -> None:
    config = PolicyConfig(name="personalizer", algorithm="ucb", arms=("a", "b"))

    async def squat() -> None:  # as a v1 create did before the name was reserved
        store = RedisStore.from_url(own_redis.url, timeout=5, log_cap=100, retention_seconds=60)
        await store.delete_policy("personalizer")
        assert await store.create_policy(config)
        await store.close()

    asyncio.run(squat())
    with on_own_redis.client() as client:
        ranked = client.post(
            "/personalizer/v1.0/rank", json={"actions": [{"id": "a", "features": [{"k": 1}]}]}
        )
        assert ranked.status_code == 409, ranked.text
        assert "SDM_PERSONALIZER_POLICY" in ranked.json()["error"]["message"]
        assert client.get("/personalizer/v1.0/configurations/service").status_code == 409
        assert client.delete("/v1/policies/personalizer").status_code == 204


# 16 ------------------------------------------------------------------------------------------


def test_without_keys_only_loopback_hosts_and_same_origin_changes_are_served(
    embedded_service: Service,
) -> None:
    with embedded_service.client() as client:
        name = created(client)
        for host in ("evil.example", "evil.example:80", "10.0.0.5"):
            assert_problem(client.get("/v1/policies", headers={"Host": host}), 421, "Host")
        assert client.get("/v1/policies", headers={"Host": "localhost:8000"}).status_code == 200
        form = {
            "Origin": "http://evil.example",
            "Content-Type": "application/x-www-form-urlencoded",
        }
        assert_problem(client.post(f"/v1/policies/{name}/reset", headers=form), 403, "Origin")
        cross = {"Sec-Fetch-Site": "cross-site"}
        assert_problem(client.delete(f"/v1/policies/{name}", headers=cross), 403, "Origin")
        port = embedded_service.port
        same = {"Origin": f"http://127.0.0.1:{port}", "Sec-Fetch-Site": "same-origin"}
        assert client.post(f"/v1/policies/{name}/reset", headers=same).status_code == 200
        assert (
            client.get("/v1/policies", headers={"Origin": "http://evil.example"}).status_code == 200
        )


# 17 ------------------------------------------------------------------------------------------


def test_docs_and_metrics_need_a_key_when_keys_are_set(keyed: Service, tmp_path: Path) -> None:
    with keyed.client() as anonymous:
        for route in ("/docs", "/openapi.json", "/redoc", "/metrics"):
            assert_problem(anonymous.get(route), 401)
        for route in ("/healthz", "/readyz"):
            assert anonymous.get(route).status_code == 200
    with keyed.client(**{"X-API-Key": CLIENT}) as client:
        for route in ("/docs", "/openapi.json", "/metrics"):
            assert client.get(route).status_code == 200, route
    public = Service(
        tmp_path,
        env={"SDM_API_KEYS": f"admin:{ADMIN},client:{CLIENT}", "SDM_PUBLIC_METRICS": "true"},
    )
    with running(public), public.client() as anonymous:
        assert anonymous.get("/metrics").status_code == 200
        assert_problem(anonymous.get("/openapi.json"), 401)


# 18 ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("keys", "message"),
    [
        ("admin:same-key-for-both-1,client:same-key-for-both-1", "listed twice"),
        ("admin: key-after-a-space-01", "whitespace"),
        ("admin:short", "at least 16"),
        ("root:a-long-enough-key-0001", '"admin:<key>" or "client:<key>"'),
        ("admin:a-long-enough-key-0001,", '"admin:<key>" or "client:<key>"'),
    ],
)
def test_malformed_api_keys_stop_the_service_at_start(
    tmp_path: Path, keys: str, message: str
) -> None:
    from tests.service.test_service_auth import serve

    result = serve(tmp_path, "--port", "1", keys=keys)
    assert result.returncode == 2, result.stderr
    assert "SDM_API_KEYS" in result.stderr and message in result.stderr
