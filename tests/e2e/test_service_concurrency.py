"""No reward is lost or learned twice under concurrent clients and several API processes.

The service runs with three uvicorn workers (each with its own model cache and its own
default-reward sweeper), once on the embedded Redis and once on a separate redis-server. 32
concurrent clients, each on two connections of its own, make 3,000 decisions on two policies
(LinUCB and epsilon-greedy) and report their rewards: most once, some twice in a row, some twice
at the same instant on two connections, some after the reward wait (once or twice), some never,
plus rewards for event ids that were never decided (or were decided by the other policy). The
clients keep a record of everything they sent and every answer they got; afterwards the
service's learned statistics, counters and event log must be exactly what that record implies.

Why the model check is exact up to rounding only: each reward is learned by a Lua script that
performs the same float64 operations as ``sdm_core`` for one update (``n += 1``, ``s += r``,
``A += x x^T``, ``b += r x``), so one update is bit-identical. But concurrent rewards reach Redis
in an order that differs from the clients' order, and float addition is not associative: a sum of
m terms, added in any order, differs from the same sum in another order by at most about
``m * eps * sum(|terms|)`` (eps = 2.2e-16), i.e. about 1e-13 of the summed magnitudes here. The
check allows 1e-9 of the summed magnitudes: far above that rounding, and far below the change one
lost or doubled reward makes (one term out of a few hundred). Counts (``n``, the counters, the
model version) are integers and are compared exactly.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import random
import signal
import time
from collections import Counter
from collections.abc import Awaitable, Callable, Iterator, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, cast

import numpy as np
import pytest
import redis

from app.store.embedded import redis_servers_in
from app.store.redis_store import PolicyKeys, state_from_fields
from sdm_core.bandits import LinUCB
from sdm_core.learner import Transition
from sdm_core.policies import make_policy
from tests.servers import RedisServer, Service, wait_until

SEED = 20240611
WORKERS = 3
EVENTS_PER_POLICY = 1500
GHOSTS_PER_POLICY = 80  # rewards for event ids never decided
CROSSED_PER_POLICY = 20  # rewards sent to the wrong policy (decided by the other one)
TASKS = 32  # concurrent clients, each with two connections
REWARD_WAIT = 2.0
ARMS = ["a0", "a1", "a2", "a3"]
D = 5
DEFAULT_REWARD = {"lin": -0.5, "greedy": 0.25}
LINUCB = {
    "name": "lin",
    "algorithm": "linucb",
    "arms": ARMS,
    "context_dim": D,
    "exploration": 0.1,
    "reward_wait_seconds": REWARD_WAIT,
    "default_reward": DEFAULT_REWARD["lin"],
}
GREEDY = {
    "name": "greedy",
    "algorithm": "epsilon_greedy",
    "arms": ARMS,
    "params": {"epsilon": 0.2},
    "exploration": 0.05,
    "reward_wait_seconds": REWARD_WAIT,
    "default_reward": DEFAULT_REWARD["greedy"],
}
POLICIES = {"lin": LINUCB, "greedy": GREEDY}

# What the client does after deciding, with its probability:
#   once      one reward within the wait                        -> accepted
#   twice     a reward, then another one                        -> accepted, duplicate
#   race      two rewards at the same instant from two clients  -> one accepted, one duplicate
#   late      one reward after the wait                         -> late (the default is learned)
#   late_dup  a reward within the wait, another after it        -> accepted, duplicate
#   late2     two rewards after the wait (none was learned)     -> late, late
#   silent    no reward                                         -> the default is learned
FATES = {
    "once": 0.50,
    "twice": 0.10,
    "race": 0.10,
    "late": 0.06,
    "late_dup": 0.04,
    "late2": 0.03,
    "silent": 0.17,
}
EXPECTED_STATUSES = {
    "once": ["accepted"],
    "twice": ["accepted", "duplicate"],
    "race": ["accepted", "duplicate"],  # in either order
    "late": ["late"],
    "late_dup": ["accepted", "duplicate"],
    "late2": ["late", "late"],
    "silent": [],
}


@dataclass
class Event:
    """One planned decision and everything the clients saw of it."""

    policy: str
    fate: str
    context: list[float] | None
    rewards: list[float]  # the values to send, in order
    client_event_id: str | None  # None: let the service generate one
    decision: dict[str, Any] = field(default_factory=dict)
    decided_at: float = 0.0
    statuses: list[str] = field(default_factory=list)  # reward answers, in arrival order
    accepted: list[float] = field(default_factory=list)  # the values answered "accepted"

    @property
    def event_id(self) -> str:
        return str(self.decision["event_id"])

    @property
    def learned(self) -> float:
        """The reward the policy must have learned for this decision."""
        if self.accepted:
            return self.accepted[0]
        return DEFAULT_REWARD[self.policy]


@dataclass
class Stray:
    """A reward for an event id the policy does not know."""

    policy: str
    event_id: str = ""
    source: Event | None = None  # decided by the other policy
    status_code: int = 0
    body: dict[str, Any] = field(default_factory=dict)


def is_late(event: Event) -> bool:
    return event.fate in ("late", "late_dup", "late2")


def plan(rng: random.Random) -> tuple[list[Event], list[Stray]]:
    events: list[Event] = []
    fates, weights = list(FATES), list(FATES.values())
    for i in range(EVENTS_PER_POLICY):
        for name in POLICIES:
            fate = rng.choices(fates, weights)[0]
            context = [rng.gauss(0.0, 1.0) for _ in range(D)] if name == "lin" else None
            n_rewards = len(EXPECTED_STATUSES[fate])
            rewards = [rng.uniform(-1.0, 3.0) for _ in range(n_rewards)]
            client_id = f"{name}-{i}" if i % 2 == 0 else None  # half with server-made ids
            events.append(Event(name, fate, context, rewards, client_id))
    strays = [
        Stray(name, event_id=f"ghost-{name}-{i}")
        for name in POLICIES
        for i in range(GHOSTS_PER_POLICY)
    ]
    for name in POLICIES:
        others = [e for e in events if e.policy != name]
        strays += [Stray(name, source=e) for e in rng.sample(others, CROSSED_PER_POLICY)]
    rng.shuffle(strays)
    return events, strays


class Connection:
    """One keep-alive HTTP/1.1 connection of a client, speaking just enough HTTP for this test.

    httpx spends 1-2 ms of CPU per request, which on a two-core machine made the test client,
    not the service, the bottleneck; this costs about 0.15 ms, so the three workers are kept
    busy and the test stays short.
    """

    IDLE_SECONDS = 2.0  # uvicorn closes a connection idle for 5 s: reconnect well before

    def __init__(self, port: int) -> None:
        self.port = port
        self.streams: tuple[asyncio.StreamReader, asyncio.StreamWriter] | None = None
        self.used_at = 0.0

    async def post(self, path: str, body: dict[str, Any]) -> tuple[int, dict[str, Any]]:
        if self.streams is not None and time.monotonic() - self.used_at > self.IDLE_SECONDS:
            await self.close()
        if self.streams is None:
            self.streams = await asyncio.open_connection("127.0.0.1", self.port)
        reader, writer = self.streams
        data = json.dumps(body).encode()
        writer.write(
            f"POST {path} HTTP/1.1\r\nhost: 127.0.0.1\r\ncontent-type: application/json\r\n"
            f"content-length: {len(data)}\r\n\r\n".encode()
            + data
        )
        head = (await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), 30)).decode("latin-1")
        status_line, *header_lines = head.split("\r\n")
        headers = dict(line.lower().split(": ", 1) for line in header_lines if line)
        payload = await reader.readexactly(int(headers["content-length"]))
        self.used_at = time.monotonic()
        return int(status_line.split()[1]), json.loads(payload)

    async def close(self) -> None:
        if self.streams is not None:
            writer, self.streams = self.streams[1], None
            writer.close()
            await writer.wait_closed()


Job = Callable[[Connection, Connection], Awaitable[None]]


async def post_reward(connection: Connection, event: Event, reward: float) -> None:
    status, body = await connection.post(
        f"/v1/policies/{event.policy}/rewards", {"event_id": event.event_id, "reward": reward}
    )
    assert status == 200, body
    event.statuses.append(body["status"])
    if body["status"] == "accepted":
        event.accepted.append(reward)


async def decide_and_reward(event: Event, connection: Connection, other: Connection) -> None:
    body: dict[str, Any] = {}
    if event.context is not None:
        body["context"] = event.context
    if event.client_event_id is not None:
        body["event_id"] = event.client_event_id
    status, decision = await connection.post(f"/v1/policies/{event.policy}/decide", body)
    assert status == 200, decision
    event.decision, event.decided_at = decision, time.monotonic()
    if event.fate in ("once", "late_dup"):
        await post_reward(connection, event, event.rewards[0])
    elif event.fate == "twice":
        await post_reward(connection, event, event.rewards[0])
        await post_reward(other, event, event.rewards[1])
    elif event.fate == "race":  # two connections (likely two workers) at the same instant
        await asyncio.gather(
            post_reward(connection, event, event.rewards[0]),
            post_reward(other, event, event.rewards[1]),
        )


async def after_the_wait(event: Event, connection: Connection, other: Connection) -> None:
    if event.fate == "late":
        await post_reward(connection, event, event.rewards[0])
    elif event.fate == "late2":
        await post_reward(connection, event, event.rewards[0])
        await post_reward(other, event, event.rewards[1])
    elif event.fate == "late_dup":
        await post_reward(other, event, event.rewards[1])


async def stray_reward(stray: Stray, connection: Connection, other: Connection) -> None:
    if stray.source is not None:
        stray.event_id = stray.source.event_id
    stray.status_code, stray.body = await connection.post(
        f"/v1/policies/{stray.policy}/rewards", {"event_id": stray.event_id, "reward": 1.0}
    )


async def run_concurrently(port: int, jobs: Sequence[Job]) -> None:
    """Run ``jobs`` with TASKS of them in flight at once, each task on two connections."""
    connections = [Connection(port) for _ in range(2 * TASKS)]
    pending: Iterator[Job] = iter(jobs)

    async def worker(k: int) -> None:
        for job in pending:  # one shared iterator: each job is taken by one worker
            await job(connections[2 * k], connections[2 * k + 1])

    try:
        await asyncio.gather(*(worker(k) for k in range(TASKS)))
    finally:
        for connection in connections:
            await connection.close()


def embedded_redis(data_dir: Path) -> tuple[redis.Redis, int]:
    """A client of the service's embedded Redis, and its pid: the redis-server working in
    ``data_dir``, and the unix socket it listens on (``/proc/net/unix``, by its descriptors)."""
    (pid,) = redis_servers_in(data_dir.resolve())
    descriptors = {os.readlink(fd) for fd in Path(f"/proc/{pid}/fd").iterdir()}
    (socket,) = {
        fields[7]
        for fields in map(str.split, Path("/proc/net/unix").read_text().splitlines()[1:])
        if len(fields) == 8 and f"socket:[{fields[6]}]" in descriptors
    }
    return redis.Redis(unix_socket_path=socket), pid


def end_process(pid: int | None) -> None:
    """End ``pid`` if it still runs (the embedded Redis, should ``sdm serve`` leave it behind)."""
    if pid is not None:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGTERM)


def wait_for_workers(service: Service, count: int) -> None:
    """Every worker has started (``ready()`` only shows that one of them answers)."""
    wait_until(
        lambda: service.log.read_text().count("Application startup complete.") >= count,
        30,
        f"{count} uvicorn workers",
    )


def assert_close(actual: np.ndarray, expected: np.ndarray, scale: np.ndarray, what: str) -> None:
    """Equal up to 1e-9 of the summed magnitudes ``scale`` (see the module docstring)."""
    error = np.abs(actual - expected)
    assert np.all(error <= 1e-9 * scale), f"{what}: max error {error.max()} vs {expected}"


def assert_arms_learned_once(
    arms: dict[str, dict[str, float]], names: Sequence[str], events: Sequence[Any], what: str
) -> tuple[np.ndarray, np.ndarray]:
    """Per arm of ``names``, ``n`` and ``reward_sum`` are those of learning each event's
    ``learned`` reward (the accepted one, or the default) exactly once. Returns the expected
    ``n`` and the rewards' magnitudes per arm (the scale of float rounding)."""
    n, s, magnitude = np.zeros(len(names)), np.zeros(len(names)), np.zeros(len(names))
    for event in events:
        k = list(names).index(event.decision["arm"])
        n[k] += 1
        s[k] += event.learned
        magnitude[k] += abs(event.learned)
    assert [arms[a]["n"] for a in names] == n.tolist()
    assert_close(np.array([arms[a]["reward_sum"] for a in names]), s, magnitude, what)
    return n, magnitude


def drive(
    service: Service, events: list[Event], strays: list[Stray]
) -> tuple[dict[str, Any], dict[str, list[dict[str, Any]]], str]:
    """Create the policies, play ``events`` and ``strays`` concurrently, wait for every default
    reward; the policies' stats, their exported logs, and how long it took."""
    with service.client() as client:
        for body in POLICIES.values():
            created = client.post("/v1/policies", json=body)
            assert created.status_code == 201, created.text

        # Decisions with their prompt rewards, and rewards for ids never decided, all at once;
        # then, once each of those decisions is past its wait, the rewards that come late and
        # rewards sent to the policy that did not make the decision.
        ghosts = [s for s in strays if s.source is None]
        crossed = [s for s in strays if s.source is not None]
        # Late rewards are for decisions of the first half, so that no one waits for them.
        order = sorted(range(len(events)), key=lambda i: i * (0.5 if is_late(events[i]) else 1))
        first = [partial(decide_and_reward, events[i]) for i in order]
        stride = len(first) // len(ghosts)
        for k, ghost in enumerate(ghosts):
            first.insert((k + 1) * stride + k, partial(stray_reward, ghost))
        started = time.monotonic()
        asyncio.run(run_concurrently(service.port, first))
        late = [e for e in events if is_late(e)]
        last_deadline = max(e.decided_at for e in late) + REWARD_WAIT + 0.3
        first_pass = time.monotonic() - started
        time.sleep(max(0.0, last_deadline - time.monotonic()))
        second = [partial(after_the_wait, e) for e in late] + [
            partial(stray_reward, s) for s in crossed
        ]
        random.Random(SEED + 1).shuffle(second)
        asyncio.run(run_concurrently(service.port, second))
        load = time.monotonic() - started

        def settled() -> bool:  # every default reward applied by the sweepers
            return all(
                client.get(f"/v1/policies/{name}/stats").json()["pending"] == 0 for name in POLICIES
            )

        wait_until(settled, 20, "no pending decisions")
        settle = time.monotonic() - started - load
        stats = {name: client.get(f"/v1/policies/{name}/stats").json() for name in POLICIES}
        logs = {
            name: [
                json.loads(line)
                for line in client.get(f"/v1/policies/{name}/events").text.splitlines()
            ]
            for name in POLICIES
        }
    timing = (
        f"{len(events)} decisions and their rewards in {load:.1f} s (first pass "
        f"{first_pass:.1f} s), settled {settle:.1f} s later"
    )
    return stats, logs, timing


@pytest.mark.slow
@pytest.mark.parametrize("backend", ["embedded", "external"])
def test_no_reward_is_lost_or_learned_twice(backend: str, tmp_path: Path) -> None:
    events, strays = plan(random.Random(SEED))
    redis_server = RedisServer(tmp_path / "redis") if backend == "external" else None
    service: Service | None = None
    embedded_pid: int | None = None
    try:
        if redis_server is not None:
            redis_server.start()
        # Made once Redis holds its port: free_port() could otherwise give both the same one.
        service = Service(
            tmp_path / "service",
            redis_url=None if redis_server is None else redis_server.url,
            workers=WORKERS,
            # Every request must get its answer: on a loaded machine a worker's event loop can
            # lag past the 0.5 s default Redis timeout, and a timed-out write answers 503 though
            # it may have been applied, which would leave the clients' record ambiguous.
            env={"SDM_REDIS_TIMEOUT_SECONDS": "5"},
        )
        service.start()
        if redis_server is None:
            store, embedded_pid = embedded_redis(service.data_dir)
        else:
            store = redis_server.client()
        wait_for_workers(service, WORKERS)
        stats, logs, timing = drive(service, events, strays)
        try:
            model = cast(dict[bytes, bytes], store.hgetall(PolicyKeys("lin").model))
        finally:
            store.close()
    finally:
        if service is not None:
            stopping = time.monotonic()
            service.stop()  # SIGTERM; SIGKILL after 20 s
            print(f"{backend}: the service took {time.monotonic() - stopping:.1f} s to stop")
        end_process(embedded_pid)
        if redis_server is not None:
            redis_server.stop()
    print(f"{backend}: {timing}")

    # Every answer is the one its place in the sequence calls for.
    for event in events:
        if event.fate == "race":
            assert sorted(event.statuses) == EXPECTED_STATUSES["race"], event
        else:
            assert event.statuses == EXPECTED_STATUSES[event.fate], event
        assert len(event.accepted) == (1 if "accepted" in EXPECTED_STATUSES[event.fate] else 0)
    for stray in strays:
        assert stray.status_code == 404, stray
        assert (stray.body["status"], stray.body["field"]) == (404, "event_id")

    for name in POLICIES:
        mine = [e for e in events if e.policy == name]
        answers = Counter(status for e in mine for status in e.statuses)
        learned_once = sum(1 for e in mine if e.accepted)
        counters = stats[name]["rewards"]
        assert counters == {
            "accepted": answers["accepted"],
            "duplicate": answers["duplicate"],
            "late": answers["late"],
            "unknown": sum(1 for s in strays if s.policy == name),
            "defaulted": len(mine) - learned_once,
            "inactive": 0,
        }
        assert counters["accepted"] + counters["defaulted"] == stats[name]["decisions"] == len(mine)
        assert stats[name]["model_version"] == len(mine)  # one learning step per decision
        assert stats[name]["pending"] == 0

        # The arm statistics are those of sdm_core learning each decision's reward once.
        arms = stats[name]["arms"]
        n, magnitude = assert_arms_learned_once(arms, ARMS, mine, "reward_sum")
        assert [arms[a]["decisions"] for a in ARMS] == n.tolist()  # each decision learned once
        if name == "greedy":
            reference = make_policy("epsilon_greedy", n_arms=len(ARMS), epsilon=0.2)
            for event in mine:
                reference.learn(Transition(None, ARMS.index(event.decision["arm"]), event.learned))
            state = reference.to_dict()["state"]
            assert state["n"] == [arms[a]["n"] for a in ARMS]
            assert_close(
                np.array([arms[a]["reward_sum"] for a in ARMS]),
                np.array(state["reward_sum"]),
                magnitude,
                "reward_sum against sdm_core",
            )

        # The event log: one line per decision, joined with the outcome the clients saw.
        log = logs[name]
        assert len(log) == len(mine)
        by_id = {line["event_id"]: line for line in log}
        assert set(by_id) == {e.event_id for e in mine}
        for event in mine:
            line = by_id[event.event_id]
            assert line["arm"] == event.decision["arm"]
            assert line["propensity"] == event.decision["propensity"]
            assert line["context"] == event.context
            assert (line["reward"], line["reward_status"]) == (
                event.learned,
                "accepted" if event.accepted else "defaulted",
            )
            assert line["duplicate_rewards"] == event.statuses.count("duplicate")
            assert line["late_rewards"] == event.statuses.count("late")
            if event.client_event_id is not None:
                assert event.event_id == event.client_event_id

    # LinUCB's A_k and b_k in Redis are those of sdm_core's LinUCB fed the same triples, with
    # the context each client sent and the reward the policy had to learn for it.
    lin = LinUCB(n_arms=len(ARMS), context_dim=D, exploration=0.1)
    A_scale = np.tile(np.eye(D), (len(ARMS), 1, 1))  # lam * I plus the |terms| summed into A_k
    b_scale = np.zeros((len(ARMS), D))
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
