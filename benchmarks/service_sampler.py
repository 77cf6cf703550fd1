"""What the dashboard's time series cost the service: the A/B of ``--timeseries off,on``, the
sampler's own round and its memory (see ``benchmarks/service.py``)."""

from __future__ import annotations

import shutil
import statistics
import tempfile
import time
from pathlib import Path

from service_processes import POLICIES, external_redis
from service_table import Cell


def print_timeseries_overhead(cells: list[Cell]) -> None:
    """The time series' cost: CPU per request with the sampler on over off, per route."""
    on = {
        (c.route, c.policy, c.backend.removesuffix("/ts-on"), c.workers, c.connections): c
        for c in cells
        if c.backend.endswith("/ts-on") and c.route != "noop"
    }
    pairs = [
        (c, on[key])
        for c in cells
        if c.backend.endswith("/ts-off")
        and (
            key := (c.route, c.policy, c.backend.removesuffix("/ts-off"), c.workers, c.connections)
        )
        in on
    ]
    if not pairs:
        return
    print("\nTime series (sampler on over off, CPU per request; 1.00 = no cost):")
    for route in ("decide", "reward"):
        group = [(off, with_) for off, with_ in pairs if off.route == route]
        if not group:
            continue
        api = [w.api_us_per_request / o.api_us_per_request for o, w in group]
        both = [
            (w.api_us_per_request + (w.redis_us_per_request or 0))
            / (o.api_us_per_request + (o.redis_us_per_request or 0))
            for o, w in group
        ]
        print(
            f"  {route:<6}: API {statistics.median(api):.3f} (median of {len(api)} cells, "
            f"{min(api):.2f}..{max(api):.2f}); API + Redis {statistics.median(both):.3f} "
            f"({min(both):.2f}..{max(both):.2f})"
        )


def sampler_round_seconds(
    workdir: Path, policies: int, rounds: int = 200, idle: bool = False
) -> dict[str, float]:
    """CPU seconds of one time-series sampling round over ``policies`` policies of the
    benchmark's kinds, on a fresh redis-server: in the sampling process and in Redis. An upper
    bound: every round writes every policy's snapshot anew (as when all of them see traffic).
    With ``idle``, the rounds of policies that see no traffic (read, compared, nothing written
    within a bucket)."""
    import asyncio

    from app.policy_config import PolicyConfig
    from app.store.redis_store import RedisStore
    from app.timeseries import Sampler, SeriesSettings

    async def measure(url: str) -> tuple[float, float]:
        store = RedisStore.from_url(url, timeout=5, log_cap=1000, retention_seconds=60)
        for i in range(policies):
            body = POLICIES["linucb" if i % 2 else "ucb"]
            await store.create_policy(
                PolicyConfig(
                    name=f"{body['name']}-{i}",
                    algorithm=body["algorithm"],
                    arms=tuple(body["arms"]),
                    context_dim=body.get("context_dim"),
                    created_at=time.time() - 1,
                )
            )
        bucket = 3600 if idle else 1
        sampler = Sampler(store, SeriesSettings(interval_seconds=1, bucket_seconds=bucket))
        await sampler.sample()
        redis0, cpu0 = await redis_cpu(store), time.process_time()
        for _ in range(rounds):
            if not idle:  # forget: every round reads back and writes every snapshot
                sampler.last.clear()
                sampler.replies.clear()
            await sampler.sample()
        cpu1, redis1 = time.process_time(), await redis_cpu(store)
        await store.close()
        return (cpu1 - cpu0) / rounds, (redis1 - redis0) / rounds

    async def redis_cpu(store: RedisStore) -> float:
        info = await store.client.info("cpu")
        return float(info["used_cpu_user"]) + float(info["used_cpu_sys"])

    with external_redis(workdir) as (url, _):
        api, redis = asyncio.run(measure(url))
    return {"api": api, "redis": redis}


def series_memory(workdir: Path, arm_counts: tuple[int, ...] = (3, 50)) -> dict[int, int]:
    """Bytes Redis holds for one policy's whole time series at the default settings (a snapshot
    per bucket over the whole retention: 1,440 a day), per number of arms: ``MEMORY USAGE`` of
    the series key with every element counted. Every arm learns in every bucket, with rewards
    that are not round numbers (the longest JSON a snapshot has)."""
    import asyncio

    import numpy as np

    from app.store.redis_store import RedisStore
    from app.timeseries import COUNTERS, SeriesSettings, SeriesStore, next_snapshot, series_key

    settings = SeriesSettings()
    buckets = settings.retention_seconds // settings.bucket_seconds

    async def measure(url: str) -> dict[int, int]:
        store = RedisStore.from_url(url, timeout=5, log_cap=1000, retention_seconds=60)
        series, rng, found = SeriesStore(store, settings), np.random.default_rng(0), {}
        start = time.time() - (buckets - 1) * settings.bucket_seconds
        for K in arm_counts:
            name, previous = f"memory-{K}", None
            n, s, decided = np.zeros(K), np.zeros(K), np.zeros(K, dtype=np.int64)
            for i in range(buckets):
                new = rng.integers(100, 1000, K)
                n, s, decided = n + new, s + rng.random(K) * new, decided + new
                counters = {key: int(decided.sum()) + i for key in COUNTERS}
                counters |= {f"decisions:{k}": int(decided[k]) for k in range(K)}
                previous = next_snapshot(
                    previous,
                    start + i * settings.bucket_seconds,
                    "epoch",
                    i,
                    counters,
                    decided.tolist(),
                    n,
                    s,
                    with_arms=True,
                )
                await series.write({name: previous})
            assert await store.client.zcard(series_key(name)) == buckets
            used = await store.client.memory_usage(series_key(name), samples=0)
            assert used is not None, f"{series_key(name)} is missing"
            found[K] = int(used)
        await store.close()
        return found

    with external_redis(workdir) as (url, _):
        return asyncio.run(measure(url))


def print_sampler_alone() -> None:
    """The sampler's CPU per round and a policy's series memory, without the load cells."""
    from app.timeseries import SeriesSettings

    settings = SeriesSettings()
    workdir = Path(tempfile.mkdtemp(prefix="sdm-bench-sampler-"))
    try:
        for policies in (2, 20):
            cost = sampler_round_seconds(workdir, policies)
            print(
                f"sampler round over {policies} policies: {1e3 * cost['api']:.2f} ms CPU in its "
                f"process, {1e3 * cost['redis']:.2f} ms in Redis; every "
                f"{settings.interval_seconds:g} s (the default) that is "
                f"{1e3 * (cost['api'] + cost['redis']) / settings.interval_seconds:.3f} ms of "
                "CPU per second"
            )
        for policies in (20, 200):
            cost = sampler_round_seconds(workdir, policies, rounds=50, idle=True)
            print(
                f"sampler round over {policies} idle policies: {1e3 * cost['api']:.2f} ms CPU in "
                f"its process, {1e3 * cost['redis']:.2f} ms in Redis"
            )
        buckets = settings.retention_seconds // settings.bucket_seconds
        for arms, size in series_memory(workdir).items():
            print(
                f"series of one policy with {arms} arms, {buckets} buckets of "
                f"{settings.bucket_seconds} s: {size / 1e6:.2f} MB in Redis "
                f"({size / buckets:.0f} bytes per bucket)"
            )
    finally:
        shutil.rmtree(workdir, ignore_errors=True)


def print_sampler_cost(cells: list[Cell], interval: float) -> None:
    """The sampler's own CPU per round, and what it adds to the service's CPU under each
    measured decide and reward cell at ``interval`` seconds between rounds."""
    policies = len({c.policy for c in cells if c.policy})
    workdir = Path(tempfile.mkdtemp(prefix="sdm-bench-sampler-"))
    try:
        cost = sampler_round_seconds(workdir, max(policies, 2))
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    per_second = (cost["api"] + cost["redis"]) / interval
    print(
        f"\nTime-series sampler, measured alone over {max(policies, 2)} policies: "
        f"{1e3 * cost['api']:.2f} ms CPU per round in its process, {1e3 * cost['redis']:.2f} ms "
        f"in Redis; every {interval:g} s that is {1e3 * per_second:.3f} ms of CPU per second"
    )
    for route in ("decide", "reward"):
        shares = [
            per_second / ((c.api_cpu + (c.redis_cpu or 0)) / 100)
            for c in cells
            if c.route == route and c.api_cpu > 0
        ]
        if shares:
            print(
                f"  {route:<6}: +{100 * statistics.median(shares):.3f}% of the service's CPU "
                f"under load (median of {len(shares)} cells, at most "
                f"{100 * max(shares):.3f}%)"
            )
