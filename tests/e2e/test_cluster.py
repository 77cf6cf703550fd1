"""The service on a Redis Cluster: real HTTP through uvicorn (two workers) on three primaries.

All keys of a policy share the hash tag ``{name}``, so a policy lives in one slot of one node and
each of its Lua scripts runs on that node alone. The tests place policies on every node (the
cluster itself says where: ``CLUSTER KEYSLOT``, ``CLUSTER SLOTS``) and check the whole API,
sessions, the default rewards the sweepers apply, the script cache of each node, a node going
down, and that no reward is lost or learned twice when many clients decide and reward on
policies of different nodes at once.
"""

from __future__ import annotations

import asyncio
import hashlib
import json
import random
import threading
import time
from collections import Counter
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, cast

import httpx
import numpy as np
import pytest
import redis

from app.store.redis_store import (
    POLICY_INDEX,
    PolicyKeys,
    RedisStore,
    load_script,
    state_from_fields,
)
from loadtests.processes import free_port
from sdm_core.bandits import LinUCB
from tests.calls import decide, reward
from tests.e2e.test_service_concurrency import (
    assert_arms_learned_once,
    assert_close,
    wait_for_workers,
)
from tests.e2e.test_service_faults import assert_unavailable
from tests.servers import RedisCluster, Service, wait_until
from tests.service.test_service_api import assert_problem

ARMS = ["a", "b", "c"]
# Three policies whose slots lie on the three primaries (redis-cli gives each a third of the
# slots; the tests check the placement rather than assume it).
SPREAD: dict[str, dict[str, Any]] = {
    "landing": {"algorithm": "ucb", "arms": ARMS},
    "banner": {"algorithm": "linucb", "arms": ARMS, "context_dim": 3, "exploration": 0.1},
    "offers": {"algorithm": "epsilon_greedy", "arms": ARMS, "params": {"epsilon": 0.2}},
}
CONTEXT = [1.0, -0.5, 0.25]


def node_of(cluster: RedisCluster, name: str) -> int:
    """The port of the primary that serves policy ``name``."""
    return cluster.port_of(PolicyKeys(name).model)


def create(client: httpx.Client, name: str, body: dict[str, Any]) -> None:
    response = client.post("/v1/policies", json={"name": name, **body})
    assert response.status_code == 201, response.text


def context_of(name: str) -> dict[str, Any]:
    return {"context": CONTEXT} if SPREAD[name]["algorithm"] == "linucb" else {}


def events_of(client: httpx.Client, name: str) -> list[dict[str, Any]]:
    return [json.loads(line) for line in client.get(f"/v1/policies/{name}/events").iter_lines()]


def policy_keys_on_node(cluster: RedisCluster, name: str) -> int:
    """How many of the policy's own keys (config, model, counters, pending, log) its node holds:
    a plain client of that node would get MOVED for a key of another node's slot."""
    keys = PolicyKeys(name)
    node = cluster.node(node_of(cluster, name))
    try:
        return int(node.exists(keys.config, keys.model, keys.counters, keys.pending, keys.log))
    finally:
        node.close()


def test_the_api_end_to_end_on_policies_of_every_node(
    redis_cluster: RedisCluster, cluster_service: Service
) -> None:
    wait = {"reward_wait_seconds": 1.0, "default_reward": -1.0}
    with cluster_service.client() as client:
        for name, body in SPREAD.items():
            create(client, name, {**body, **wait})
        nodes = {name: node_of(redis_cluster, name) for name in SPREAD}
        assert len(set(nodes.values())) >= 2, nodes  # the policies are spread over the nodes
        # Each policy's keys are on the node of its slot: config and model so far.
        assert all(policy_keys_on_node(redis_cluster, name) == 2 for name in SPREAD)
        listed = {p["name"] for p in client.get("/v1/policies").json()}
        assert set(SPREAD) <= listed

        decided: dict[str, dict[str, str]] = {}
        for name in SPREAD:
            ids = {
                fate: decide(client, name, event_id=f"{name}-{fate}", **context_of(name))[
                    "event_id"
                ]
                for fate in ("rewarded", "late", "silent")
            }
            assert reward(client, name, ids["rewarded"], 2.5) == "accepted"
            assert reward(client, name, ids["rewarded"], 9.0) == "duplicate"
            assert_problem(
                client.post(f"/v1/policies/{name}/rewards", json={"event_id": "no", "reward": 1}),
                404,
                "event_id",
            )
            decided[name] = ids
            assert policy_keys_on_node(redis_cluster, name) == 5  # + counters, pending, log

        def settled() -> bool:  # past the wait, the sweepers learned the default rewards
            return all(
                client.get(f"/v1/policies/{name}/stats").json()["pending"] == 0 for name in SPREAD
            )

        wait_until(settled, 10, "default rewards on every node")
        for name, ids in decided.items():
            assert reward(client, name, ids["late"], 5.0) == "late"
            stats = client.get(f"/v1/policies/{name}/stats").json()
            assert stats["rewards"] == {
                "accepted": 1,
                "duplicate": 1,
                "late": 1,
                "unknown": 1,
                "defaulted": 2,
                "inactive": 0,
            }, name
            assert stats["decisions"] == 3 and stats["model_version"] == 3
            assert sum(arm["n"] for arm in stats["arms"].values()) == 3
            assert sum(arm["reward_sum"] for arm in stats["arms"].values()) == 2.5 - 2 * 1.0
            outcomes = {
                e["event_id"]: (e["reward"], e["reward_status"], e["late_rewards"])
                for e in events_of(client, name)
            }
            assert outcomes == {
                ids["rewarded"]: (2.5, "accepted", 0),
                ids["late"]: (-1.0, "defaulted", 1),
                ids["silent"]: (-1.0, "defaulted", 0),
            }

        for name, ids in decided.items():
            reset = client.post(f"/v1/policies/{name}/reset")
            assert reset.status_code == 200 and reset.json()["model_version"] == 4
            stats = client.get(f"/v1/policies/{name}/stats").json()
            assert stats["decisions"] == 0 and stats["pending"] == 0
            assert set(stats["rewards"].values()) == {0}
            assert all(arm["n"] == 0 for arm in stats["arms"].values())
            assert_problem(  # a decision from before the reset no longer takes rewards
                client.post(
                    f"/v1/policies/{name}/rewards", json={"event_id": ids["silent"], "reward": 1}
                ),
                404,
                "event_id",
            )
            assert decide(client, name, **context_of(name))["model_version"] == 4

            assert client.delete(f"/v1/policies/{name}").status_code == 204
            assert_problem(client.get(f"/v1/policies/{name}"), 404)
            assert_problem(client.post(f"/v1/policies/{name}/decide", json={}), 404)
            assert policy_keys_on_node(redis_cluster, name) == 0
        assert not set(SPREAD) & {p["name"] for p in client.get("/v1/policies").json()}
    with redis_cluster.client() as cluster:
        assert not set(SPREAD) & {n.decode() for n in cluster.smembers(POLICY_INDEX)}


def test_a_session_steps_learns_and_is_abandoned_on_a_cluster(
    cluster_service: Service,
) -> None:
    """step_decide, step_reward and expire also write the session's hash, a key the last two
    find in the event rather than in KEYS: in the policy's slot, so on the script's node."""
    name = "journey"
    body = {
        "algorithm": "qlearning",
        "arms": ARMS,
        "n_states": 10,
        "params": {"gamma": 0.9, "alpha": 0.5},
        "exploration": 0.2,
        "reward_wait_seconds": 1.0,
        "default_reward": -2.0,
    }
    with cluster_service.client() as client:
        create(client, name, body)
        first = decide(client, name, session_id="visit-1", state=3)
        assert reward(client, name, first["event_id"], 0.0, next_state=7) == "accepted"
        session = client.get(f"/v1/policies/{name}/sessions/visit-1").json()
        assert (session["status"], session["expected_state"], session["steps"]) == ("open", 7, 1)
        second = decide(client, name, session_id="visit-1", state=7)
        assert second["step"] == 1
        assert reward(client, name, second["event_id"], 40.0, done=True) == "accepted"
        ended = client.get(f"/v1/policies/{name}/sessions/visit-1").json()
        assert (ended["status"], ended["return"], ended["steps"]) == ("done", 40.0, 2)

        left = decide(client, name, session_id="visit-2", state=1)  # never rewarded
        wait_until(
            lambda: client.get(f"/v1/policies/{name}/stats").json()["pending"] == 0,
            10,
            "the abandoned step's default reward",
        )
        abandoned = client.get(f"/v1/policies/{name}/sessions/visit-2").json()
        assert (abandoned["status"], abandoned["return"]) == ("abandoned", -2.0)

        stats = client.get(f"/v1/policies/{name}/stats").json()
        assert stats["sessions"] == {"started": 2, "done": 1, "abandoned": 1}
        assert stats["rewards"]["accepted"] == 2 and stats["rewards"]["defaulted"] == 1
        assert stats["model_version"] == 3
        # Q-learning with alpha = 0.5 (notes §9.2.1): terminal steps learn half their reward.
        assert stats["states"]["7"]["q"][second["arm"]] == 20.0
        assert stats["states"]["1"]["q"][left["arm"]] == -1.0
        assert [e["reward_status"] for e in events_of(client, name)] == [
            "accepted",
            "accepted",
            "defaulted",
        ]


def test_redis_runs_a_script_on_keys_of_its_node_only(redis_cluster: RedisCluster) -> None:
    """What expire.lua and step_reward.lua rely on: Redis lets a script touch a key it was not
    given in KEYS if the node serves that key's slot (the policy's own keys always are)."""
    model, other = PolicyKeys("landing").model, PolicyKeys("banner").model
    assert node_of(redis_cluster, "landing") != node_of(redis_cluster, "banner")
    touch = "return redis.call('EXISTS', ARGV[1])"
    node = redis_cluster.node(node_of(redis_cluster, "landing"))
    try:
        assert node.eval(touch, 1, model, PolicyKeys("landing").event("e1")) == 0
        with pytest.raises(redis.ResponseError, match="non local key"):
            node.eval(touch, 1, model, other)
    finally:
        node.close()


def test_scripts_load_on_every_primary_and_again_after_a_flush(
    redis_cluster: RedisCluster, cluster_service: Service
) -> None:
    """redis-py sends EVALSHA to the node of the first key's slot; on NOSCRIPT it loads the
    script on every primary and retries. A node loses its scripts when it restarts or a
    replica takes over: the service must carry on."""
    shas = {n: hashlib.sha1(load_script(n).encode()).hexdigest() for n in ("decide", "reward")}
    nodes = [redis_cluster.node(port) for port in redis_cluster.ports]
    try:
        with cluster_service.client() as client:
            create(client, "scripts", {"algorithm": "ucb", "arms": ARMS})
            assert reward(client, "scripts", decide(client, "scripts")["event_id"], 1.0) == (
                "accepted"
            )
            for node in nodes:
                assert node.script_exists(*shas.values()) == [True, True]
                node.script_flush()
            # Both workers meet NOSCRIPT: more decisions than one worker takes in a row.
            for _ in range(6):
                event_id = decide(client, "scripts")["event_id"]
                assert reward(client, "scripts", event_id, 1.0) == "accepted"
            for node in nodes:
                assert node.script_exists(*shas.values()) == [True, True]
            assert client.get("/v1/policies/scripts/stats").json()["rewards"]["accepted"] == 7
    finally:
        for node in nodes:
            node.close()


@pytest.mark.slow
def test_a_down_node_fails_its_policies_fast_and_the_service_recovers(tmp_path: Path) -> None:
    cluster = RedisCluster(tmp_path / "cluster")
    service: Service | None = None
    try:
        cluster.start()
        service = Service(
            tmp_path / "service",
            redis_url=cluster.url,
            workers=2,
            env={"SDM_REDIS_CLUSTER": "true"},
        )
        service.start()
        with service.client() as client:
            for name, body in SPREAD.items():
                create(client, name, body)
                decide(client, name, **context_of(name))
            down, up = "offers", "landing"
            port = node_of(cluster, down)
            assert node_of(cluster, up) != port
            cluster.stop_node(port)
            for _ in range(4):  # on both workers
                started = time.monotonic()
                response = client.post(f"/v1/policies/{down}/decide", json={})
                assert_unavailable(response, time.monotonic() - started)
                assert_problem(client.get("/readyz"), 503)
                decide(client, up)  # the other nodes serve their policies on
            assert client.get("/healthz").status_code == 200

            cluster.start_node(port)  # empty (no persistence) but still owning its slots
            wait_until(cluster.is_ok, 20, "the cluster, whole again")
            wait_until(lambda: client.get("/readyz").status_code == 200, 10, "readyz")
            # The node came back empty: its policy is gone, and can be made again.
            assert_problem(client.post(f"/v1/policies/{down}/decide", json={}), 404)
            create(client, down, SPREAD[down])
            for _ in range(4):
                decide(client, down)
                decide(client, up)
    finally:
        if service is not None:
            service.stop()
        cluster.stop()


def test_an_unreachable_cluster_is_a_connection_error() -> None:
    """redis-py reports it with an exception of its own; the store raises ConnectionError, the
    error the API answers with a fast 503, as it does for a single Redis that is down."""

    async def attempt() -> None:
        store = RedisStore.from_url(
            f"redis://127.0.0.1:{free_port()}",
            timeout=0.5,
            log_cap=100,
            retention_seconds=60.0,
            cluster=True,
        )
        try:
            with pytest.raises(redis.ConnectionError):
                await store.ping()
            with pytest.raises(redis.ConnectionError):
                await store.record_reward("landing", "e1", 1.0)
        finally:
            await store.close()

    started = time.monotonic()
    asyncio.run(attempt())
    assert time.monotonic() - started < 2.0


# -- no reward is lost ---------------------------------------------------------------------------

SEED = 20240612
THREADS = 24  # concurrent clients, each a thread with its own keep-alive connection
EVENTS_PER_POLICY = 300
GHOSTS_PER_POLICY = 20  # rewards for event ids never decided
REWARD_WAIT = 3.0
D = 4
CONCURRENT: dict[str, dict[str, Any]] = {  # one policy per primary
    "lin": {"algorithm": "linucb", "context_dim": D, "exploration": 0.1, "default_reward": -0.5},
    "greedy": {"algorithm": "epsilon_greedy", "params": {"epsilon": 0.2}, "default_reward": 0.25},
    "ucb": {"algorithm": "ucb", "exploration": 0.05, "default_reward": 1.5},
}
# What the client does after deciding, with its probability, and the answers it must get:
FATES = {"once": 0.45, "twice": 0.15, "race": 0.15, "late": 0.05, "silent": 0.20}
EXPECTED_STATUSES = {
    "once": ["accepted"],
    "twice": ["accepted", "duplicate"],  # one after the other
    "race": ["accepted", "duplicate"],  # at the same instant from two threads, in any order
    "late": ["late"],  # after the wait: the default is learned
    "silent": [],  # the default is learned
}


@dataclass
class Planned:
    """One decision to make, and everything the clients were told about it."""

    policy: str
    fate: str
    context: list[float] | None
    rewards: list[float]
    decision: dict[str, Any] = field(default_factory=dict)
    decided_at: float = 0.0
    statuses: list[str] = field(default_factory=list)  # reward answers, in arrival order
    accepted: list[float] = field(default_factory=list)  # the values answered "accepted"

    @property
    def learned(self) -> float:
        """The reward the policy must have learned for this decision, exactly once."""
        default: float = CONCURRENT[self.policy]["default_reward"]
        return self.accepted[0] if self.accepted else default


class ThreadClients:
    """One keep-alive HTTP client per thread."""

    def __init__(self, service: Service) -> None:
        self.service, self.local, self.lock = service, threading.local(), threading.Lock()
        self.clients: list[httpx.Client] = []

    def get(self) -> httpx.Client:
        client: httpx.Client | None = getattr(self.local, "client", None)
        if client is None:
            client = self.local.client = self.service.client()
            with self.lock:
                self.clients.append(client)
        return client

    def close(self) -> None:
        for client in self.clients:
            client.close()


def plan(rng: random.Random) -> list[Planned]:
    events = []
    for name, body in CONCURRENT.items():
        for _ in range(EVENTS_PER_POLICY):
            fate = rng.choices(list(FATES), list(FATES.values()))[0]
            context = [rng.gauss(0.0, 1.0) for _ in range(D)] if "context_dim" in body else None
            rewards = [rng.uniform(-1.0, 3.0) for _ in range(max(1, len(EXPECTED_STATUSES[fate])))]
            events.append(Planned(name, fate, context, rewards))
    rng.shuffle(events)  # policies of every node in flight at once
    return events


def test_no_reward_is_lost_or_learned_twice_on_a_cluster(
    redis_cluster: RedisCluster, cluster_service: Service
) -> None:
    events = plan(random.Random(SEED))
    clients = ThreadClients(cluster_service)
    ghosts: list[httpx.Response] = []

    def send(event: Planned, value: float, barrier: threading.Barrier | None = None) -> None:
        client = clients.get()
        if barrier is not None:
            barrier.wait(10)
        response = client.post(
            f"/v1/policies/{event.policy}/rewards",
            json={"event_id": event.decision["event_id"], "reward": value},
        )
        assert response.status_code == 200, response.text
        status = response.json()["status"]
        event.statuses.append(status)  # list.append is atomic: the racers may share an event
        if status == "accepted":
            event.accepted.append(value)

    def decide_and_reward(event: Planned) -> None:
        body = {} if event.context is None else {"context": event.context}
        event.decision = decide(clients.get(), event.policy, **body)
        event.decided_at = time.monotonic()
        if event.fate == "once":
            send(event, event.rewards[0])
        elif event.fate == "twice":
            send(event, event.rewards[0])
            send(event, event.rewards[1])
        elif event.fate == "race":
            barrier = threading.Barrier(2)
            pair = [racers.submit(send, event, value, barrier) for value in event.rewards]
            for future in pair:
                future.result()

    def ghost(name: str, i: int) -> None:
        ghosts.append(
            clients.get().post(
                f"/v1/policies/{name}/rewards", json={"event_id": f"ghost-{i}", "reward": 1.0}
            )
        )

    jobs: list[Callable[[], None]] = [partial(decide_and_reward, e) for e in events]
    rng = random.Random(SEED + 1)
    for i in range(GHOSTS_PER_POLICY):
        for name in CONCURRENT:
            jobs.insert(rng.randrange(len(jobs)), partial(ghost, name, i))
    with cluster_service.client() as client:
        for name, body in CONCURRENT.items():
            create(client, name, {"arms": ARMS, "reward_wait_seconds": REWARD_WAIT, **body})
        assert len({node_of(redis_cluster, name) for name in CONCURRENT}) == 3
        wait_for_workers(cluster_service, 2)
        started = time.monotonic()
        try:
            with ThreadPoolExecutor(THREADS) as pool, ThreadPoolExecutor(2 * THREADS) as racers:
                for future in [pool.submit(job) for job in jobs]:
                    future.result()
                late = [e for e in events if e.fate == "late"]
                past_the_wait = max(e.decided_at for e in late) + REWARD_WAIT + 0.3
                time.sleep(max(0.0, past_the_wait - time.monotonic()))
                for future in [pool.submit(send, e, e.rewards[0]) for e in late]:
                    future.result()
        finally:
            clients.close()
        load = time.monotonic() - started

        def settled() -> bool:
            return all(
                client.get(f"/v1/policies/{name}/stats").json()["pending"] == 0
                for name in CONCURRENT
            )

        wait_until(settled, 20, "no pending decisions")
        stats = {name: client.get(f"/v1/policies/{name}/stats").json() for name in CONCURRENT}
        logs = {name: events_of(client, name) for name in CONCURRENT}
    with redis_cluster.client() as cluster:
        model = cast(dict[bytes, bytes], cluster.hgetall(PolicyKeys("lin").model))
    print(f"{len(events)} decisions and their rewards in {load:.1f} s")

    for event in events:  # every answer is the one its fate calls for
        if event.fate == "race":
            assert sorted(event.statuses) == EXPECTED_STATUSES["race"], event
        else:
            assert event.statuses == EXPECTED_STATUSES[event.fate], event
    assert len(ghosts) == GHOSTS_PER_POLICY * len(CONCURRENT)
    for response in ghosts:
        assert_problem(response, 404, "event_id")

    for name in CONCURRENT:
        mine = [e for e in events if e.policy == name]
        answers = Counter(status for e in mine for status in e.statuses)
        learned_once = sum(1 for e in mine if e.accepted)
        assert stats[name]["rewards"] == {
            "accepted": answers["accepted"],
            "duplicate": answers["duplicate"],
            "late": answers["late"],
            "unknown": GHOSTS_PER_POLICY,
            "defaulted": len(mine) - learned_once,
            "inactive": 0,
        }
        assert stats[name]["decisions"] == stats[name]["model_version"] == len(mine)

        # The arm statistics are those of learning each decision's reward exactly once: the
        # accepted one, or the default.
        assert_arms_learned_once(stats[name]["arms"], ARMS, mine, name)

        by_id = {line["event_id"]: line for line in logs[name]}  # one line per decision
        assert len(logs[name]) == len(by_id) == len(mine)
        for event in mine:
            line = by_id[event.decision["event_id"]]
            assert (line["arm"], line["reward"]) == (event.decision["arm"], event.learned)
            assert line["reward_status"] == ("accepted" if event.accepted else "defaulted")

    # LinUCB's A_k and b_k are those of sdm_core's LinUCB fed the same (x, arm, reward).
    lin = LinUCB(n_arms=len(ARMS), context_dim=D, exploration=0.1)
    A_scale, b_scale = np.tile(np.eye(D), (len(ARMS), 1, 1)), np.zeros((len(ARMS), D))
    for event in events:
        if event.policy == "lin":
            k, x = ARMS.index(event.decision["arm"]), np.array(event.context)
            lin.update(x, k, event.learned)
            A_scale[k] += np.abs(np.outer(x, x))
            b_scale[k] += np.abs(event.learned * x)
    learned = state_from_fields(model, {"A", "b"})
    for k in range(len(ARMS)):
        assert_close(learned["A"][k], lin.A[k], A_scale[k], f"A_{k}")
        assert_close(learned["b"][k], lin.b[k], b_scale[k], f"b_{k}")
