"""All of the service's state, in Redis: policies, their learned statistics, events, the log.

Keys of one policy share the hash tag ``{name}``, so each Lua script touches a single Redis
Cluster slot::

    sdm:{name}:config     string  the PolicyConfig as JSON
    sdm:{name}:model      hash    version, epoch, kind, K, d, n, s (+ A:<k>, b:<k> for LinUCB)
    sdm:{name}:counters   hash    decisions, decisions:<k>, accepted, duplicate, late, unknown,
                                  defaulted
    sdm:{name}:pending    zset    event ids awaiting a reward, scored by their deadline (ms)
    sdm:{name}:ev:<id>    hash    one decision: arm, packed context, deadline, epoch, state,
                                  the decision as JSON; expires after the reward wait plus the
                                  retention time
    sdm:{name}:log        stream  decisions and reward outcomes, capped (XADD MAXLEN ~)
    sdm:policies          set     the names of all policies (an index; not part of any script)

Arrays (n, s, A_k, b_k, contexts) are little-endian float64 strings. Every update several
processes can race on is one Lua script (``lua/``), so it is atomic on the server, and its
arithmetic is that of ``sdm_core`` to the last bit. Time comes from the Redis server's clock, the
one clock every API process shares.
"""

from __future__ import annotations

import json
import uuid
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from redis.asyncio import Redis
from redis.asyncio.retry import Retry
from redis.backoff import NoBackoff

from app.policy_config import PolicyConfig, state_arrays

LUA_DIR = Path(__file__).parent / "lua"
POLICY_INDEX = "sdm:policies"
RewardStatus = Literal["accepted", "duplicate", "late"]


def load_script(name: str) -> str:
    """A script of ``lua/`` with the shared functions of ``common.lua`` before it."""
    return (LUA_DIR / "common.lua").read_text() + "\n" + (LUA_DIR / f"{name}.lua").read_text()


def pack(values: np.ndarray) -> bytes:
    return np.ascontiguousarray(values, dtype="<f8").tobytes()


def unpack(data: bytes, shape: tuple[int, ...]) -> np.ndarray:
    return np.frombuffer(data, dtype="<f8").reshape(shape).astype(np.float64)


def raw(value: object) -> bytes:
    """A Redis reply known to be bytes (the client does not decode responses)."""
    assert isinstance(value, bytes)
    return value


def text(value: object) -> str:
    return raw(value).decode()


def json_number(value: float) -> str:
    """``value`` as a JSON number that Lua's ``tonumber`` reads back exactly (shortest repr)."""
    return repr(float(value))


def initial_arrays(config: PolicyConfig) -> tuple[bytes, bytes, bytes]:
    """Packed zeros for n and s, and LinUCB's initial A_k and b_k (empty for other kinds),
    taken from a fresh sdm_core policy so the store starts where the library does."""
    zeros = pack(np.zeros(config.n_arms))
    if config.kind != "linucb":
        return zeros, b"", b""
    initial = state_arrays(config.new_policy())
    return zeros, pack(initial["A"][0]), pack(initial["b"][0])


class PolicyKeys:
    """The Redis keys of one policy."""

    def __init__(self, name: str) -> None:
        self.prefix = f"sdm:{{{name}}}"
        self.config = f"{self.prefix}:config"
        self.model = f"{self.prefix}:model"
        self.counters = f"{self.prefix}:counters"
        self.pending = f"{self.prefix}:pending"
        self.log = f"{self.prefix}:log"
        self.event_prefix = f"{self.prefix}:ev:"

    def event(self, event_id: str) -> str:
        return self.event_prefix + event_id


@dataclass(frozen=True)
class LearnedModel:
    """A policy's learned statistics as read from Redis at one version."""

    version: int
    epoch: str
    arrays: dict[str, np.ndarray]


class PolicyNotFoundError(LookupError):
    """No policy of that name."""


class RedisStore:
    """The small interface through which the service reads and changes its state."""

    def __init__(self, client: Redis, log_cap: int, retention_seconds: float) -> None:
        self.client = client
        self.log_cap = log_cap
        self.retention_ms = int(retention_seconds * 1000)
        self._create = client.register_script(load_script("create"))
        self._reset = client.register_script(load_script("reset"))
        self._decide = client.register_script(load_script("decide"))
        self._reward = client.register_script(load_script("reward"))
        self._expire = client.register_script(load_script("expire"))

    @classmethod
    def from_url(
        cls, url: str, *, timeout: float, log_cap: int, retention_seconds: float
    ) -> RedisStore:
        """A store on ``url`` that fails fast (no retries) so the API can answer 503 at once."""
        client = Redis.from_url(
            url,
            socket_timeout=timeout,
            socket_connect_timeout=timeout,
            retry=Retry(NoBackoff(), 0),
            health_check_interval=0,
        )
        return cls(client, log_cap, retention_seconds)

    async def close(self) -> None:
        await self.client.aclose()

    async def ping(self) -> bool:
        return bool(await self.client.ping())

    # -- policies ------------------------------------------------------------------------------

    async def create_policy(self, config: PolicyConfig) -> bool:
        """Store a new policy with its initial model; ``False`` if the name is taken."""
        keys = PolicyKeys(config.name)
        zeros, A0, b0 = initial_arrays(config)
        await self.client.sadd(POLICY_INDEX, config.name)  # first, so no policy is unindexed
        created = await self._create(
            keys=[keys.config, keys.model, keys.counters],
            args=[
                config.to_json(),
                config.kind,
                config.n_arms,
                config.context_dim or 0,
                uuid.uuid4().hex,
                zeros,
                A0,
                b0,
            ],
        )
        return bool(created)

    async def get_config(self, name: str) -> PolicyConfig | None:
        text = await self.client.get(PolicyKeys(name).config)
        return None if text is None else PolicyConfig.from_json(text)

    async def list_configs(self) -> list[PolicyConfig]:
        names = sorted(text(n) for n in await self.client.smembers(POLICY_INDEX))
        configs = [await self.get_config(name) for name in names]
        return [config for config in configs if config is not None]

    async def delete_policy(self, name: str) -> bool:
        keys = PolicyKeys(name)
        deleted = await self.client.delete(
            keys.config, keys.model, keys.counters, keys.pending, keys.log
        )
        await self.client.srem(POLICY_INDEX, name)
        return bool(deleted)

    async def reset_policy(self, config: PolicyConfig) -> int:
        """Back to the initial model; returns the new version."""
        keys = PolicyKeys(config.name)
        version = await self._reset(
            keys=[keys.model, keys.pending, keys.counters, keys.log],
            args=[uuid.uuid4().hex, *initial_arrays(config), self.log_cap],
        )
        if int(version) < 0:
            raise PolicyNotFoundError(config.name)
        return int(version)

    # -- the learned model ---------------------------------------------------------------------

    async def model_version(self, name: str) -> tuple[int, str] | None:
        """The model's (version, epoch); a new epoch means a reset or a re-created policy."""
        version, epoch = await self.client.hmget(PolicyKeys(name).model, ["version", "epoch"])
        return None if version is None else (int(version), text(epoch))

    async def arm_statistics(self, config: PolicyConfig) -> tuple[int, np.ndarray, np.ndarray]:
        """(version, n, s): the model version and the learned count and reward sum per arm."""
        version, n, s = await self.client.hmget(
            PolicyKeys(config.name).model, ["version", "n", "s"]
        )
        if version is None:
            raise PolicyNotFoundError(config.name)
        return int(version), unpack(raw(n), (config.n_arms,)), unpack(raw(s), (config.n_arms,))

    async def load_model(self, config: PolicyConfig) -> LearnedModel | None:
        reply = await self.client.hgetall(PolicyKeys(config.name).model)
        fields = {raw(key): raw(value) for key, value in reply.items()}
        if not fields:
            return None
        K, d = config.n_arms, config.context_dim or 0
        arrays = {"n": unpack(fields[b"n"], (K,)), "s": unpack(fields[b"s"], (K,))}
        if config.kind == "linucb":
            arrays["A"] = np.stack([unpack(fields[f"A:{k}".encode()], (d, d)) for k in range(K)])
            arrays["b"] = np.stack([unpack(fields[f"b:{k}".encode()], (d,)) for k in range(K)])
        return LearnedModel(
            version=int(fields[b"version"]), epoch=text(fields[b"epoch"]), arrays=arrays
        )

    # -- decisions and rewards -----------------------------------------------------------------

    async def record_decision(
        self,
        config: PolicyConfig,
        event_id: str,
        arm: int,
        x: np.ndarray | None,
        decision: dict[str, Any],
    ) -> dict[str, Any] | None:
        """Store the event, its deadline and its log entry in one atomic step.

        Returns ``None`` for a new event, or the decision already stored under ``event_id``.
        """
        keys = PolicyKeys(config.name)
        wait_ms = int(config.reward_wait_seconds * 1000)
        result = await self._decide(
            keys=[keys.model, keys.event(event_id), keys.pending, keys.log, keys.counters],
            args=[
                event_id,
                arm,
                b"" if x is None else pack(x),
                wait_ms,
                wait_ms + self.retention_ms,
                json.dumps(decision, allow_nan=False),
                self.log_cap,
            ],
        )
        outcome = result[0].decode()
        if outcome == "missing":
            raise PolicyNotFoundError(config.name)
        if outcome == "exists":
            stored: dict[str, Any] = json.loads(result[1])
            return stored
        return None

    async def record_reward(
        self, name: str, event_id: str, reward: float
    ) -> tuple[RewardStatus | Literal["unknown"], int | None]:
        """Join ``reward`` to its event; learn it if it is the first within the reward wait.

        Returns the outcome and, unless the event is unknown, the index of its arm.
        """
        keys = PolicyKeys(name)
        result = await self._reward(
            keys=[keys.model, keys.event(event_id), keys.pending, keys.log, keys.counters],
            args=[event_id, json_number(reward), self.log_cap, json.dumps(event_id)],
        )
        status: RewardStatus | Literal["unknown", "missing"] = text(result[0])  # type: ignore[assignment]
        if status == "missing":
            raise PolicyNotFoundError(name)
        if status == "unknown":
            return "unknown", None
        return status, int(result[2])

    async def apply_default_rewards(self, config: PolicyConfig, batch: int) -> tuple[int, int]:
        """Learn the default reward for up to ``batch`` decisions past their reward wait.

        Returns (defaults applied, events taken off the pending set); fewer taken than ``batch``
        means none is left due.
        """
        keys = PolicyKeys(config.name)
        applied, taken = await self._expire(
            keys=[keys.model, keys.pending, keys.log, keys.counters],
            args=[keys.event_prefix, json_number(config.default_reward), self.log_cap, batch],
        )
        return int(applied), int(taken)

    # -- reading back --------------------------------------------------------------------------

    async def counters(self, name: str) -> dict[str, int]:
        counts = await self.client.hgetall(PolicyKeys(name).counters)
        return {text(key): int(value) for key, value in counts.items()}

    async def pending_count(self, name: str) -> int:
        return int(await self.client.zcard(PolicyKeys(name).pending))

    async def log_entries(
        self, name: str, chunk: int = 1000
    ) -> AsyncIterator[tuple[str, dict[str, Any]]]:
        """The log, oldest first, as ``(type, data)``, read ``chunk`` entries at a time."""
        key, start = PolicyKeys(name).log, "-"
        while True:
            entries = await self.client.xrange(key, min=start, max="+", count=chunk) or []
            for _, fields in entries:
                assert fields is not None
                yield text(fields[b"type"]), json.loads(fields[b"data"])
            if len(entries) < chunk:
                return
            start = "(" + text(entries[-1][0])
