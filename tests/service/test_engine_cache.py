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
from app.schemas import DecideRequest
from app.settings import Settings
from app.store.redis_store import RedisStore
from tests.servers import RedisServer

CONFIG = PolicyConfig(name="cache-q", algorithm="qlearning", arms=("a", "b", "c"), n_states=126)


async def fresh_policy(
    redis_server: RedisServer, config: PolicyConfig
) -> tuple[RedisStore, DecisionEngine]:
    """The policy ``config`` created anew, and an engine whose cache is stale at every call."""
    store = RedisStore.from_url(redis_server.url, timeout=2, log_cap=1000, retention_seconds=60)
    await store.delete_policy(config.name)
    assert await store.create_policy(config)
    return store, DecisionEngine(store, Settings(model_refresh_seconds=0))


def test_a_burst_of_requests_on_a_stale_model_reads_it_once(redis_server: RedisServer) -> None:
    asyncio.run(burst_on_a_stale_model(redis_server))


async def burst_on_a_stale_model(redis_server: RedisServer) -> None:
    store, engine = await fresh_policy(redis_server, CONFIG)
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


LINUCB = PolicyConfig(name="cache-linucb", algorithm="linucb", arms=("a", "b", "c"), context_dim=4)


def test_rewards_leave_the_model_to_the_next_decision(redis_server: RedisServer) -> None:
    """A reward needs the policy's config, not its model: under rewards alone nothing reads the
    model (for LinUCB at d = 128 that was a quarter of the API's CPU per reward, re-reading A
    and inverting it at every refresh); the next decision reads it once, rewards included."""
    asyncio.run(rewards_then_a_decision(redis_server))


async def rewards_then_a_decision(redis_server: RedisServer) -> None:
    store, engine = await fresh_policy(redis_server, LINUCB)
    context = [1.0, 0.0, 0.5, 0.0]
    for i in range(20):
        await engine.decide(LINUCB.name, DecideRequest(context=context, event_id=f"e{i}"))

    monitor = redis_server.client()
    monitor.config_resetstat()
    statuses = [await engine.reward(LINUCB.name, f"e{i}", 1.0) for i in range(20)]
    rewards_read = monitor.info("commandstats").get("cmdstat_hgetall", {}).get("calls", 0)
    decision = await engine.decide(LINUCB.name, DecideRequest(context=context, event_id="next"))
    decision_read = monitor.info("commandstats")["cmdstat_hgetall"]["calls"] - rewards_read
    monitor.close()

    assert statuses == ["accepted"] * 20
    assert rewards_read == 0
    assert decision_read == 1
    assert decision.model_version == 20  # it decided with every reward learned
    await store.delete_policy(LINUCB.name)
    await store.close()
