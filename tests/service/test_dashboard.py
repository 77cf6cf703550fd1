"""The dashboard's data over real HTTP: the time series add up to what ``stats`` reports, the
evaluations are kept with a bound against their baselines, the page and its assets carry no data
and need no key while every data call does, and /docs and /redoc load only bundled files.

The browser itself is tested in ``tests/service/test_dashboard_browser.py``.
"""

from __future__ import annotations

import asyncio
import math
import re
import time
import tomllib
import uuid
from collections.abc import Iterator
from typing import Any

import httpx
import numpy as np
import pytest

from app.policy_config import PolicyConfig
from app.store.redis_store import RedisStore
from app.timeseries import (
    LOCK,
    Sampler,
    SeriesSettings,
    SeriesStore,
    Snapshot,
    arm_interval,
    next_snapshot,
    series_key,
)
from tests.calls import decide, reward
from tests.servers import REPO, RedisCluster, RedisServer, Service, running, wait_until

ADMIN, CLIENT = "adm-7d1e5c9a-42b8f0", "cli-3a9f62d1-8e7c45"
#: Fast time series for the tests: a sample every 0.2 s into buckets of 2 s.
SERIES_ENV = {"SDM_TIMESERIES_INTERVAL_SECONDS": "0.2", "SDM_TIMESERIES_BUCKET_SECONDS": "2"}
ARMS = ["red", "green", "blue"]
MEANS = [0.2, 0.5, 0.8]


@pytest.fixture(scope="module")
def keyed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    env = {**SERIES_ENV, "SDM_API_KEYS": f"admin:{ADMIN},client:{CLIENT}"}
    service = Service(tmp_path_factory.mktemp("dashboard"), env=env)
    with running(service):
        yield service


def admin(service: Service) -> httpx.Client:
    return service.client(**{"X-API-Key": ADMIN})


def traffic(
    client: httpx.Client, name: str, decisions: int, seed: int, skip: float = 0.0
) -> list[tuple[str, float]]:
    """``decisions`` decisions with Bernoulli(MEANS[arm]) rewards, a ``skip`` share of them left
    without a reward (so they are defaulted): the (arm, reward) of each rewarded decision."""
    rng = np.random.default_rng(seed)
    rewarded = []
    for i in range(decisions):
        decision = decide(client, name, event_id=f"{name}-{seed}-{i}")
        if rng.random() < skip:
            continue
        value = float(rng.random() < MEANS[ARMS.index(decision["arm"])])
        assert reward(client, name, decision["event_id"], value) == "accepted"
        rewarded.append((decision["arm"], value))
    return rewarded


def create(client: httpx.Client, **body: Any) -> str:
    name = f"dash-{uuid.uuid4().hex[:8]}"
    response = client.post("/v1/policies", json={"name": name, "arms": ARMS, **body})
    assert response.status_code == 201, response.text
    return name


def test_series_add_up_to_the_stats_and_bound_each_arms_mean(keyed: Service) -> None:
    with admin(keyed) as client:
        name = create(client, algorithm="epsilon_greedy", params={"epsilon": 0.3})
        stop = time.monotonic() + 3.0  # several buckets and many samples of traffic
        i = 0
        while time.monotonic() < stop:
            traffic(client, name, 50, seed=i)
            client.post(f"/v1/policies/{name}/decide", json={"event_id": f"x{i}"})  # pending
            i += 1
        stats = client.get(f"/v1/policies/{name}/stats").json()

        def caught_up() -> dict[str, Any] | None:
            series = client.get(f"/v1/policies/{name}/series").json()
            points = series["points"]
            return series if sum(p["decisions"] for p in points) == stats["decisions"] else None

        wait_until(caught_up, 10, "the series to reach the stats")
        series = caught_up()
        assert series is not None
        # What the page polls after its first read: the buckets from the last one it has on.
        middle = series["points"][len(series["points"]) // 2]["bucket"]
        expected = [p for p in series["points"] if p["bucket"] >= middle]
        tail = client.get(f"/v1/policies/{name}/series", params={"since": middle}).json()
        assert tail["points"][: len(expected)] == expected
    points = series["points"]
    assert len(points) >= 2 and series["arms"] == ARMS and series["bucket_seconds"] == 2
    assert [p["bucket"] for p in points] == sorted({p["bucket"] for p in points})
    for key in ("accepted", "defaulted", "late", "duplicate", "unknown"):
        assert sum(p[key] for p in points) == stats["rewards"][key], key
    learned = sum(arm["n"] for arm in stats["arms"].values())
    total = sum(arm["reward_sum"] for arm in stats["arms"].values())
    assert sum(p["learned"] for p in points) == learned
    assert sum(p["reward"] for p in points) == pytest.approx(total)
    for p in points:  # rates per minute over each bucket's time, reward per learned decision
        assert p["per_minute"]["decisions"] == pytest.approx(60 * p["decisions"] / p["seconds"])
        if p["learned"]:
            assert p["reward_per_decision"] == pytest.approx(p["reward"] / p["learned"])
        shares = [s for s in p["arms"]["share"] if s is not None]
        assert not shares or sum(shares) == pytest.approx(1.0)
    last = points[-1]["arms"]
    for k, arm in enumerate(ARMS):
        n, s = stats["arms"][arm]["n"], stats["arms"][arm]["reward_sum"]
        assert last["n"][k] == n and last["mean"][k] == pytest.approx(s / n)
        low, high = last["low"][k], last["high"][k]
        assert low is not None and high is not None and low <= s / n <= high
        # The batch-means interval is about the i.i.d. one (rewards are Bernoulli here).
        mean = s / n
        iid = 1.96 * math.sqrt(mean * (1 - mean) / n)
        assert 0.4 * iid <= (high - low) / 2 <= 2.5 * iid, (arm, n, low, high, iid)


def test_the_interval_of_known_batches() -> None:
    # Batches of rewards 1,1 | 0,0 | 1,0: mean 0.5, batch means 1, 0, 0.5.
    n, s = 6.0, 3.0
    q = 2.0**2 / 2 + 0.0 + 1.0**2 / 2  # sum of delta_s^2 / delta_n
    low, high = arm_interval(n, s, q, 3)
    variance = (2 * (1 - 0.5) ** 2 + 2 * (0 - 0.5) ** 2 + 2 * 0.0) / (3 - 1)
    half = 1.959963984540054 * math.sqrt(variance / n)
    assert (low, high) == pytest.approx((0.5 - half, 0.5 + half))
    assert arm_interval(6.0, 3.0, 1.5, 1) == (None, None)  # one batch: no spread to measure


def test_evaluations_against_baselines_are_kept_newest_first_with_a_bound(
    keyed: Service,
) -> None:
    with admin(keyed) as client:
        name = create(client, algorithm="ucb", exploration=1.0)  # uniform logging
        rewarded = traffic(client, name, 150, seed=7)
        body = {"candidates": ["ucb", "epsilon_greedy:epsilon=0.1"], "bootstrap": 20}
        response = client.post(
            f"/v1/policies/{name}/evaluations", json={**body, "fixed_arm": "green"}, timeout=60
        )
        assert response.status_code == 200, response.text
        record = response.json()
    rewards = np.array([value for _, value in rewarded])
    assert record["events"] == len(rewarded) and record["baselines"] == ["uniform", "always green"]
    logging = record["logging"]
    assert logging["n"] == len(rewarded)
    assert logging["value"] == pytest.approx(rewards.mean())
    half = 1.959963984540054 * rewards.std(ddof=1) / math.sqrt(len(rewards))
    assert logging["normal_ci"] == pytest.approx([rewards.mean() - half, rewards.mean() + half])
    by_label = {c["label"]: c["estimates"] for c in record["candidates"]}
    assert set(by_label) == {"ucb", "epsilon_greedy:epsilon=0.1", "uniform", "always green"}
    # On a uniform log, IPS of the uniform policy is the log's mean reward, and IPS of always
    # showing one arm is K times its rewards' share of the sum.
    assert by_label["uniform"]["ips"]["value"] == pytest.approx(rewards.mean())
    green = sum(value for arm, value in rewarded if arm == "green")
    assert by_label["always green"]["ips"]["value"] == pytest.approx(3 * green / len(rewarded))
    for estimates in by_label.values():
        for estimate in estimates.values():
            low, high = estimate["normal_ci"]
            assert low <= estimate["value"] <= high

    with admin(keyed) as client:
        for seed in range(11):  # the 12th evaluation pushes the first two out
            quick = {"candidates": [], "bootstrap": 0, "seed": seed, "estimators": ["ips"]}
            assert client.post(f"/v1/policies/{name}/evaluations", json=quick).status_code == 200
        kept = client.get(f"/v1/policies/{name}/evaluations").json()
        assert len(kept) == 10 and record["id"] not in {r["id"] for r in kept}
        assert [r["at"] for r in kept] == sorted((r["at"] for r in kept), reverse=True)
        bad = client.post(f"/v1/policies/{name}/evaluations", json={"fixed_arm": "purple"})
        assert bad.status_code == 422 and bad.json()["field"] == "fixed_arm"
    with keyed.client(**{"X-API-Key": CLIENT}) as client:  # the log is admin's to read
        assert client.get(f"/v1/policies/{name}/evaluations").status_code == 403
        assert client.post(f"/v1/policies/{name}/evaluations", json={}).status_code == 403


def test_the_page_is_public_and_dataless_and_every_data_call_needs_a_key(keyed: Service) -> None:
    with admin(keyed) as client:
        name = create(client, algorithm="ucb")
        decide(client, name)
    with keyed.client() as anonymous:
        assert anonymous.get("/", follow_redirects=False).headers["location"] == "/ui/"
        page = anonymous.get("/ui/")
        assert page.status_code == 200 and name not in page.text
        assert "Content-Security-Policy" in page.text and "connect-src 'self'" in page.text
        policy = dict(
            directive.strip().split(" ", 1)
            for directive in page.headers["content-security-policy"].split(";")
        )
        # Nothing loaded from, nor sent to, anything but this service; no framing.
        assert policy["default-src"] == policy["connect-src"] == "'self'"
        assert policy["script-src"] == "'self'" and policy["frame-ancestors"] == "'none'"
        assert page.headers["x-content-type-options"] == "nosniff"
        assets = re.findall(r'(?:src|href)="(/ui/static/[^"]+)"', page.text)
        assert len(assets) >= 4
        for asset in assets:
            assert anonymous.get(asset).status_code == 200, asset
        for path in ("/v1/dashboard/policies", f"/v1/policies/{name}/series"):
            assert anonymous.get(path).status_code == 401, path
            with keyed.client(**{"X-API-Key": "wrong-key-0123456789"}) as wrong:
                assert wrong.get(path).status_code == 401
            with keyed.client(**{"X-API-Key": CLIENT}) as client:
                assert client.get(path).status_code == 200
        assert anonymous.get("/docs").status_code == 401  # keys set: docs need one (by default)
    with keyed.client(**{"X-API-Key": CLIENT}) as client:
        rows = {row["name"]: row for row in client.get("/v1/dashboard/policies").json()}
        assert rows[name]["decisions"] == 1 and rows[name]["algorithm"] == "ucb"
        assert rows[name]["arms"] == ARMS and rows[name]["model_version"] == 0


def test_docs_and_redoc_load_only_bundled_assets(keyed: Service) -> None:
    with admin(keyed) as client:  # with keys, the docs need one (the assets do not)
        for path in ("/docs", "/redoc"):
            page = client.get(path).text
            urls = re.findall(r"""(?:src|href|url)\s*[=:]\s*['"]([^'"]+)['"]""", page)
            assert urls, path
            for url in urls:
                assert url.startswith("/"), (path, url)  # nothing from another site
                assert client.get(url).status_code == 200, (path, url)
        assert "fonts.googleapis" not in client.get("/redoc").text
        for licence in ("uplot/LICENSE", "swagger-ui/LICENSE", "redoc/LICENSE"):
            assert client.get(f"/ui/static/vendor/{licence}").status_code == 200


def test_one_sampler_at_a_time_and_a_takeover_continues_the_series(
    redis_server: RedisServer,
) -> None:
    async def scenario() -> None:
        store = RedisStore.from_url(redis_server.url, timeout=2, log_cap=1000, retention_seconds=60)
        settings = SeriesSettings(interval_seconds=0.2, bucket_seconds=1)
        first, second = Sampler(store, settings), Sampler(store, settings)
        name = f"sampled-{uuid.uuid4().hex[:8]}"
        config = PolicyConfig(
            name=name, algorithm="ucb", arms=("a", "b"), created_at=time.time() - 1
        )
        assert await store.create_policy(config)
        assert await first.sample() >= 1
        assert await second.sample() == 0  # the first holds the lock
        await store.client.delete("sdm:timeseries:lock")  # as if the first had died
        await asyncio.sleep(1.1)  # the next bucket
        assert await second.sample() >= 1
        snapshots = await second.series.snapshots(name)
        assert len(snapshots) == 2 and snapshots[1].previous == snapshots[0].t
        assert await store.client.ttl(series_key(name)) > 0
        await store.delete_policy(name)
        await store.close()

    asyncio.run(scenario())


def test_idle_policies_cost_the_sampler_two_reads_a_round_and_a_write_a_bucket(
    redis_server: RedisServer,
) -> None:
    async def scenario() -> tuple[int, dict[str, int], dict[str, int], list[Snapshot]]:
        store = RedisStore.from_url(redis_server.url, timeout=2, log_cap=1000, retention_seconds=60)
        names = [f"idle-{i}-{uuid.uuid4().hex[:6]}" for i in range(30)]
        for name in names:
            config = PolicyConfig(name=name, algorithm="ucb", arms=("a", "b"), created_at=1.0)
            assert await store.create_policy(config)
        sampler = Sampler(store, SeriesSettings(interval_seconds=0.2, bucket_seconds=2))
        await store.client.delete(LOCK)  # a sampler of another test may hold it still
        while int(await sampler.series.server_time()) % 2:  # start at a bucket's start
            await asyncio.sleep(0.05)
        assert await sampler.sample() >= len(names)
        sampled = len(sampler.policies)  # with those other tests left on this server

        async def calls() -> dict[str, int]:
            stats = await store.client.info("commandstats")
            return {k.removeprefix("cmdstat_"): v["calls"] for k, v in stats.items()}

        await store.client.config_resetstat()
        for _ in range(3):  # the same bucket: read, compared, nothing written
            assert await sampler.sample() == 0
        within = await calls()
        await asyncio.sleep(2.0)  # the next bucket: the same figures written once
        await store.client.config_resetstat()
        assert await sampler.sample() == sampled
        across = await calls()
        series = await sampler.series.snapshots(names[0])
        for name in names:
            await store.delete_policy(name)
        await store.close()
        return sampled, within, across, series

    sampled, within, across, series = asyncio.run(scenario())
    assert within.get("hgetall") == within.get("hmget") == 3 * sampled
    assert not {"zadd", "zremrangebyscore", "expire"} & set(within)
    assert across.get("zadd") == sampled
    first, second = series
    assert second.previous == first.t and second.counters == first.counters
    assert (second.n, second.q, second.b) == (first.n, first.q, first.b)


def test_a_series_keeps_only_its_retention_and_expires(redis_server: RedisServer) -> None:
    """Bounded memory: at most retention / bucket + 1 snapshots whatever the run's length, and
    the key goes away one retention after its last write (a deleted policy's series too)."""

    async def scenario() -> tuple[list[float], int]:
        store = RedisStore.from_url(redis_server.url, timeout=2, log_cap=1000, retention_seconds=60)
        settings = SeriesSettings(bucket_seconds=10, retention_seconds=30)
        series, name = SeriesStore(store, settings), f"bounded-{uuid.uuid4().hex[:8]}"
        previous, start = None, 1_000_000.0
        for i in range(20):  # 20 buckets written, one snapshot each
            n = np.array([i + 1.0, 2.0 * i])
            previous = next_snapshot(
                previous, start + 10 * i, "e", i, {"decisions": 3 * i}, [i, 2 * i], n, n / 2, True
            )
            await series.write({name: previous})
        kept = [snapshot.t for snapshot in await series.snapshots(name)]
        ttl = await store.client.ttl(series_key(name))
        await store.client.delete(series_key(name))
        await store.close()
        return kept, ttl

    kept, ttl = asyncio.run(scenario())
    # The current bucket and the three before it (30 s of retention), the oldest trimmed.
    assert kept == [1_000_000.0 + 10 * i for i in (16, 17, 18, 19)]
    assert 30 < ttl <= 40


def test_the_sampler_on_a_redis_cluster_keeps_each_series_in_its_policys_slot(
    redis_cluster: RedisCluster,
) -> None:
    async def scenario() -> list[str]:
        store = RedisStore.from_url(
            redis_cluster.url, timeout=2, log_cap=1000, retention_seconds=60, cluster=True
        )
        sampler = Sampler(store, SeriesSettings(interval_seconds=0.2, bucket_seconds=1))
        names = [f"clustered-{i}-{uuid.uuid4().hex[:6]}" for i in range(4)]
        for name in names:
            config = PolicyConfig(name=name, algorithm="ucb", arms=("a", "b"), created_at=1.0)
            assert await store.create_policy(config)
        # The cluster is the suite's: other tests' policies may be on it too.
        assert await sampler.sample() >= len(names)
        latest = await sampler.series.latest(names)
        assert all(snapshot is not None and snapshot.previous is None for snapshot in latest)
        for name in names:
            await store.delete_policy(name)
        await store.close()
        return names

    for name in asyncio.run(scenario()):
        # The series lives on the node of the policy's other keys (its hash tag's slot).
        model = f"sdm:{{{name}}}:model"
        assert redis_cluster.port_of(series_key(name)) == redis_cluster.port_of(model)


def test_every_dashboard_file_is_package_data() -> None:
    """``pip install .`` (the Docker image) ships every file the page and the docs load."""
    project = tomllib.loads((REPO / "pyproject.toml").read_text())
    patterns = project["tool"]["setuptools"]["package-data"]["app.dashboard"]
    static = REPO / "app" / "dashboard"
    files = [path for path in (static / "static").rglob("*") if path.is_file()]
    assert len(files) >= 15
    for path in files:
        relative = path.relative_to(static)
        assert any(relative.match(pattern) for pattern in patterns), relative
