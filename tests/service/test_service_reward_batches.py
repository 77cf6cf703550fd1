"""Concurrent rewards are applied exactly as if they had been sent one by one.

A process sends its hot Redis commands on one pipelined connection (``app/store/pipelined.py``):
concurrent requests go out together and their replies come back in order. Batching must change
nothing a client or the model sees: every reward answers the status it would have had alone,
and the model learns each event's reward once. The rewards are dyadic rationals and the contexts
small multiples of 1/4, so every sum is exact in float64 whatever the order it is taken in, and
the two models must be equal to the bit.
"""

from __future__ import annotations

import asyncio
import random
import uuid
from collections import Counter
from dataclasses import dataclass
from typing import Any

import httpx
import numpy as np
import pytest

from app.store.redis_store import PolicyKeys, state_from_fields
from sdm_core.learner import Transition
from sdm_core.policies import make_policy
from tests.servers import RedisServer, Service

ARMS = ["a", "b", "c"]
EVENTS = 120
DUPLICATES = 40
UNKNOWN = 20
GONE_EVENTS = 20


@dataclass(frozen=True)
class Reward:
    policy: str  # "kept" or "gone"
    event_id: str
    value: float


def create(client: httpx.Client, algorithm: str) -> str:
    name = f"batch-{uuid.uuid4().hex[:10]}"
    body: dict[str, Any] = {"name": name, "algorithm": algorithm, "arms": ARMS}
    if algorithm == "linucb":
        body["context_dim"] = 3
    response = client.post("/v1/policies", json=body)
    assert response.status_code == 201, response.text
    return name


#: Each event's context (``None`` for a context-free policy).
Contexts = dict[str, list[float] | None]


def decide_all(client: httpx.Client, name: str, contexts: Contexts) -> dict[str, str]:
    arms = {}
    for event_id, context in contexts.items():
        body: dict[str, Any] = {"event_id": event_id}
        if context is not None:
            body["context"] = context
        response = client.post(f"/v1/policies/{name}/decide", json=body)
        assert response.status_code == 200, response.text
        arms[event_id] = response.json()["arm"]
    return arms


def post(name: str, reward: Reward) -> tuple[str, dict[str, Any]]:
    return f"/v1/policies/{name}/rewards", {"event_id": reward.event_id, "reward": reward.value}


def outcome(response: httpx.Response) -> tuple[int, str | None]:
    status = response.json().get("status") if response.status_code == 200 else None
    return response.status_code, status


async def send_together(url: str, targets: dict[str, str], batch: list[Reward]) -> list[Any]:
    limits = httpx.Limits(max_connections=64, max_keepalive_connections=64)
    async with httpx.AsyncClient(base_url=url, timeout=30, limits=limits) as client:
        requests = [post(targets[reward.policy], reward) for reward in batch]
        responses = await asyncio.gather(*(client.post(path, json=body) for path, body in requests))
    return [outcome(response) for response in responses]


def model_fields(redis_server: RedisServer, name: str) -> dict[bytes, bytes]:
    client = redis_server.client()
    try:
        fields: dict[bytes, bytes] = client.hgetall(PolicyKeys(name).model)  # type: ignore[assignment]
    finally:
        client.close()
    return fields


@pytest.mark.parametrize("algorithm", ["ucb", "linucb"])
def test_concurrent_rewards_are_applied_as_if_sent_one_by_one(
    external_service: Service, redis_server: RedisServer, algorithm: str
) -> None:
    rng = random.Random(17)
    event_ids = [f"ev-{i}" for i in range(EVENTS)]
    contexts: Contexts = {
        event_id: [rng.randint(-4, 4) / 4 for _ in range(3)] if algorithm == "linucb" else None
        for event_id in event_ids
    }
    with external_service.client() as client:
        together, alone, gone = (create(client, algorithm) for _ in range(3))
        arms = decide_all(client, together, contexts)
        assert decide_all(client, alone, contexts) == arms  # the same event-seeded draws
        decide_all(client, gone, {f"gone-{i}": contexts[event_ids[i]] for i in range(GONE_EVENTS)})
        assert client.delete(f"/v1/policies/{gone}").status_code == 204

    first = [Reward("kept", e, rng.randint(0, 8) / 8) for e in event_ids]
    repeats = [Reward("kept", e, rng.randint(0, 8) / 8) for e in rng.sample(event_ids, DUPLICATES)]
    unknown = [Reward("kept", f"never-{i}", 1.0) for i in range(UNKNOWN)]
    for_gone = [Reward("gone", f"gone-{i}", 1.0) for i in range(GONE_EVENTS)]
    batch = first + repeats + unknown + for_gone
    order = list(range(len(batch)))
    rng.shuffle(order)
    batch = [batch[i] for i in order]

    outcomes_together = asyncio.run(
        send_together(external_service.url, {"kept": together, "gone": gone}, batch)
    )
    with external_service.client() as client:
        outcomes_alone = []
        for reward in batch:
            path, body = post({"kept": alone, "gone": gone}[reward.policy], reward)
            outcomes_alone.append(outcome(client.post(path, json=body)))

    # Alone, the first reward of an event is accepted and a repeat is a duplicate; together, any
    # one of an event's rewards may come first, so the statuses per event are compared.
    def by_event(outcomes: list[tuple[int, str | None]]) -> dict[tuple[str, str], list[Any]]:
        grouped: dict[tuple[str, str], list[Any]] = {}
        for reward, result in zip(batch, outcomes, strict=True):
            grouped.setdefault((reward.policy, reward.event_id), []).append(result)
        return {key: sorted(results, key=str) for key, results in grouped.items()}

    assert by_event(outcomes_together) == by_event(outcomes_alone)
    counts = Counter(status or code for code, status in outcomes_alone)
    assert counts == {"accepted": EVENTS, "duplicate": DUPLICATES, 404: UNKNOWN + GONE_EVENTS}

    # Each way, every event's reward is learned once: the one its accepted request carried.
    for name, outcomes in ((together, outcomes_together), (alone, outcomes_alone)):
        learned = {
            reward.event_id: reward.value
            for reward, (_, status) in zip(batch, outcomes, strict=True)
            if reward.policy == "kept" and status == "accepted"
        }
        assert sorted(learned) == sorted(event_ids)
        expected = make_policy(algorithm, n_arms=len(ARMS), **params(algorithm))
        for event_id, value in learned.items():
            context = contexts[event_id]
            x = None if context is None else np.array(context)
            expected.learn(Transition(x, ARMS.index(arms[event_id]), value))
        wanted = expected.state_arrays()  # the store keeps them under the library's names
        arrays = state_from_fields(model_fields(redis_server, name), set(wanted))
        for array_name, array in wanted.items():
            np.testing.assert_array_equal(arrays[array_name], array, err_msg=array_name)


def params(algorithm: str) -> dict[str, Any]:
    return {"context_dim": 3} if algorithm == "linucb" else {}
