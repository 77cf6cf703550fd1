"""Each API process's cached model: one read of Redis per refresh, however many requests wait.

Under load every reward moves the model version, so each refresh finds a new model. When each
request that found the cache stale read the model itself, a burst of requests read it once each:
in a 30-second load test most of the API's CPU went there and latencies grew to 9 s, close to
the clients' timeout. The requests that find the cache stale now share one refresh.
"""

from __future__ import annotations

import asyncio

from app.engine import DecisionEngine
from app.policy_config import PolicyConfig
from app.settings import Settings
from app.store.redis_store import RedisStore
from tests.servers import RedisServer

CONFIG = PolicyConfig(name="cache-q", algorithm="qlearning", arms=("a", "b", "c"), n_states=126)


def test_a_burst_of_requests_on_a_stale_model_reads_it_once(redis_server: RedisServer) -> None:
    asyncio.run(burst_on_a_stale_model(redis_server))


async def burst_on_a_stale_model(redis_server: RedisServer) -> None:
    store = RedisStore.from_url(redis_server.url, timeout=2, log_cap=1000, retention_seconds=60)
    await store.delete_policy(CONFIG.name)
    assert await store.create_policy(CONFIG)
    engine = DecisionEngine(store, Settings(model_refresh_seconds=0))  # stale at every call
    before = await engine.cached_policy(CONFIG.name)
    await store.record_step(CONFIG, "e0", "s0", 1, 0, {"event_id": "e0"})
    assert (await store.record_step_reward(CONFIG.name, "e0", 1.0, None))[0] == "accepted"

    monitor = redis_server.client()
    monitor.config_resetstat()
    policies = await asyncio.gather(*(engine.cached_policy(CONFIG.name) for _ in range(100)))
    model_reads = monitor.info("commandstats")["cmdstat_hgetall"]["calls"]
    monitor.close()

    assert model_reads == 1
    assert all(policy is policies[0] for policy in policies)
    assert policies[0].version == before.version + 1  # the reward is in the model read
    assert policies[0].policy.to_dict() != before.policy.to_dict()
    await store.delete_policy(CONFIG.name)
    await store.close()
