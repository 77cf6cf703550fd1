"""All of the service's state, in Redis: policies, their learned statistics, events, the log.

Keys of one policy share the hash tag ``{name}``, so each Lua script touches a single Redis
Cluster slot::

    sdm:{name}:config     string  the PolicyConfig as JSON
    sdm:{name}:model      hash    version, epoch, revision (of the config), kind, K, d, n, s
                                  (+ shared, A:<k>, b:<k> for LinUCB, or when its model is
                                  shared b:0 and A by rows A:0:<i>; Q:<s>, N:<s>, gamma, alpha,
                                  alpha_decay for Q-learning)
    sdm:{name}:counters   hash    decisions, decisions:<k>, accepted, duplicate, late, unknown,
                                  defaulted
    sdm:{name}:pending    zset    event ids awaiting a reward, scored by their deadline (ms)
    sdm:{name}:ev:<id>    hash    one decision: arm, packed context (or state id and session
                                  key), deadline, epoch, state (pending, inactive until
                                  activated, rewarded, defaulted), its reward aggregation
                                  (fixed at the decision) and summed reward, the decision as
                                  JSON; expires after the reward wait plus the retention time
    sdm:{name}:session:<id> hash  one session (Q-learning): status, pending event, expected
                                  state, steps, return, epoch; expires like its last event
    sdm:{name}:slots:<id> string  the slot ids of a multi-slot rank (JSON), for its Activate;
                                  expires like its events
    sdm:{name}:log        stream  decisions and reward outcomes, capped (XADD MAXLEN ~)
    sdm:policies          set     the names of all policies (an index; not part of any script)

On a Redis Cluster (``from_url(..., cluster=True)``) each script runs on the node serving its
policy's slot. ``expire.lua`` and ``step_reward.lua`` also touch event and session keys they
compute from a prefix with the same hash tag, not passed in ``KEYS``: those keys are in the slot
of the script's declared keys, so the node serves them and Redis (7.0 tested) runs the script
(it refuses a key the node does not serve). Redis routes only declared keys during a slot
migration, so move a policy's slot (resharding) while nothing writes to it. The ``sdm:policies``
index lives in a slot of its own and is only ever read or written by a command of its own, never
together with a policy's keys.

Arrays (n, s, A_k, b_k, contexts) are little-endian float64 strings. Every update several
processes can race on is one Lua script (``lua/``), so it is atomic on the server, and its
arithmetic is that of ``sdm_core`` to the last bit. Time comes from the Redis server's clock, the
one clock every API process shares.
"""

from __future__ import annotations

import dataclasses
import json
import uuid
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pydantic_core
from redis.asyncio import BlockingConnectionPool, Redis
from redis.asyncio.cluster import RedisCluster
from redis.asyncio.retry import Retry
from redis.backoff import NoBackoff
from redis.commands.core import AsyncScript
from redis.exceptions import (
    ClusterDownError,
    ConnectionError,
    NoScriptError,
    RedisClusterUnreachableError,
    SlotNotCoveredError,
)

from app.policy_config import PolicyConfig
from app.store.pipelined import PipelinedClient

LUA_DIR = Path(__file__).parent / "lua"
POLICY_INDEX = "sdm:policies"
#: Moves whenever a policy is created, deleted or changes settings: the sweeper's cue to re-read.
POLICY_REVISION = "sdm:policies:revision"
SWEEPER_LOCK = "sdm:sweeper"
#: Policies the sweeper should visit at its next round: an activated deferred decision keeps the
#: deadline it was ranked with, which can come before the sweeper's next planned visit.
SWEEP_SOON = "sdm:sweeper:soon"
RewardStatus = Literal["accepted", "duplicate", "late", "inactive"]
ActivateStatus = Literal["activated", "active", "late", "unknown"]


def load_script(name: str) -> str:
    """A script of ``lua/`` with the shared functions of ``common.lua`` before it."""
    return (LUA_DIR / "common.lua").read_text() + "\n" + (LUA_DIR / f"{name}.lua").read_text()


def json_bytes(value: Any) -> bytes:
    """``value`` as compact JSON by pydantic-core's encoder: the decision paths' records, in a
    sixth of the standard library's time. Non-finite numbers, which the request validation
    keeps out, would be written as null, never as the non-JSON ``NaN``."""
    return pydantic_core.to_json(value, inf_nan_mode="null")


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


#: What the store keeps for every policy, whatever its algorithm: the learned count and reward
#: sum of each arm (for a counting bandit, its whole state; for the others, its statistics).
ARM_STATISTICS = ("n", "reward_sum")


def state_fields(arrays: dict[str, np.ndarray]) -> list[bytes | str]:
    """State arrays as the model hash's fields (name, value pairs): a vector whole, a matrix by
    rows (``Q:<s>``), a stack of matrices by rows (``A:<k>:<i>``). A reward then rewrites only the
    rows it changes (``lua/common.lua``)."""
    fields: list[bytes | str] = []
    for name, array in arrays.items():
        if array.ndim == 1:
            fields += [name, pack(array)]
        else:
            for index in np.ndindex(array.shape[:-1]):
                fields += [":".join((name, *map(str, index))), pack(array[index])]
    return fields


def state_from_fields(fields: dict[bytes, bytes], names: set[str]) -> dict[str, np.ndarray]:
    """The arrays ``names`` from the model hash's fields (the inverse of :func:`state_fields`)."""
    rows: dict[str, dict[tuple[int, ...], np.ndarray]] = {name: {} for name in names}
    for key, value in fields.items():
        name, *position = key.decode().split(":")
        if name in rows:
            rows[name][tuple(map(int, position))] = np.frombuffer(value, dtype="<f8")
    arrays = {}
    for name, parts in rows.items():
        if () in parts:  # a vector
            arrays[name] = parts[()].astype(np.float64)
            continue
        indices = np.array(list(parts))
        array = np.empty((*(indices.max(axis=0) + 1), len(next(iter(parts.values())))))
        for index, row in parts.items():
            array[index] = row
        arrays[name] = array
    return arrays


def initial_fields(config: PolicyConfig) -> list[bytes | str]:
    """The model hash's initial fields as name, value pairs: the state of a fresh sdm_core
    policy under its names, with what the update needs (``lua/common.lua``)."""
    policy = config.new_policy()
    zeros = np.zeros(config.n_arms)
    arrays = {name: zeros for name in ARM_STATISTICS} | policy.state_arrays()
    meta: list[bytes | str] = ["kind", config.kind, "K", str(config.n_arms)]
    meta += ["d", str(config.context_dim or 0)]
    for name in policy.update_parameters:
        value = getattr(policy, name)
        meta += [name, ("1" if value else "0") if isinstance(value, bool) else json_number(value)]
    return meta + state_fields(arrays)


def state_names(config: PolicyConfig) -> set[str]:
    """The state arrays the store keeps for ``config``'s policy."""
    cls = config.policy_class
    names = {f.name for f in dataclasses.fields(cls) if not f.init}
    return (names - set(cls.derived_fields)) | set(ARM_STATISTICS)


class PolicyKeys:
    """The Redis keys of one policy."""

    def __init__(self, name: str) -> None:
        self.prefix = f"sdm:{{{name}}}"
        self.config = f"{self.prefix}:config"
        self.model = f"{self.prefix}:model"
        self.counters = f"{self.prefix}:counters"
        self.pending = f"{self.prefix}:pending"
        #: What each pending decision needs to be learned, and the summed rewards of those
        #: with reward aggregation ``sum``, until it is learned (see ``lua/common.lua``).
        self.pending_data = f"{self.prefix}:pending:data"
        self.pending_sums = f"{self.prefix}:pending:sums"
        self.log = f"{self.prefix}:log"
        self.event_prefix = f"{self.prefix}:ev:"

    def event(self, event_id: str) -> str:
        return self.event_prefix + event_id

    def session(self, session_id: str) -> str:
        return f"{self.prefix}:session:{session_id}"

    def slots(self, epoch: str, event_id: str) -> str:
        return f"{self.prefix}:slots:{epoch}:{event_id}"


@dataclass(frozen=True)
class LearnedModel:
    """A policy's learned statistics as read from Redis at one version."""

    version: int
    epoch: str
    revision: int
    arrays: dict[str, np.ndarray]


@dataclass(frozen=True)
class StepRecord:
    """What became of a session step: ``ok`` (recorded: ``data`` is the decision with its
    ``step``), ``exists`` (this event id was decided before: ``data`` is that decision), or why
    the session cannot take it (``data["detail"]``): ``ended`` (with the session's status),
    ``awaiting`` (the event id whose reward is awaited), ``mismatch`` (the state expected)."""

    outcome: Literal["ok", "exists", "ended", "awaiting", "mismatch"]
    data: dict[str, Any]


class PolicyNotFoundError(LookupError):
    """No policy of that name."""


class EntryTooLargeError(ValueError):
    """A decision whose log entry would exceed the store's limit (nothing was written)."""

    def __init__(self, size: int, limit: int) -> None:
        super().__init__(
            f"the decision's log entry would take {size} bytes, more than the limit of {limit} "
            "(SDM_MAX_LOG_ENTRY_BYTES): send a smaller context"
        )


class FailFastCluster(RedisCluster):
    """A Redis Cluster client whose outage errors are those of a single Redis.

    redis-py reports an unreachable cluster, a slot no node serves and ``CLUSTERDOWN`` with
    cluster-specific exceptions; raised as ``ConnectionError`` they get the service's fast 503
    with ``Retry-After``, as a down single Redis does.
    """

    async def execute_command(self, *args: Any, **kwargs: Any) -> Any:
        try:
            return await super().execute_command(*args, **kwargs)
        except (RedisClusterUnreachableError, SlotNotCoveredError, ClusterDownError) as error:
            raise ConnectionError(str(error)) from error


class RedisStore:
    """The small interface through which the service reads and changes its state."""

    def __init__(
        self,
        client: Redis | RedisCluster,
        log_cap: int,
        retention_seconds: float,
        max_entry_bytes: int = 65_536,
        fast: PipelinedClient | None = None,
    ) -> None:
        self.client = client
        #: The hot commands' client (one pipelined connection), where Redis is a single server.
        self.fast = fast
        self.log_cap = log_cap
        self.max_entry_bytes = max_entry_bytes
        self.retention_ms = int(retention_seconds * 1000)
        self._create = client.register_script(load_script("create"))
        self._reset = client.register_script(load_script("reset"))
        self._decide = client.register_script(load_script("decide"))
        self._reward = client.register_script(load_script("reward"))
        self._expire = client.register_script(load_script("expire"))
        self._activate = client.register_script(load_script("activate"))
        self._update = client.register_script(load_script("update"))
        self._step_decide = client.register_script(load_script("step_decide"))
        self._step_reward = client.register_script(load_script("step_reward"))
        self._sweeper_lock = client.register_script(load_script("sweeper_lock"))
        self._migrate = client.register_script(load_script("migrate"))

    @classmethod
    def from_url(
        cls,
        url: str,
        *,
        timeout: float,
        log_cap: int,
        retention_seconds: float,
        cluster: bool = False,
        max_connections: int = 256,
        max_entry_bytes: int = 65_536,
    ) -> RedisStore:
        """A store on ``url`` that fails fast (no retries) so the API can answer 503 at once.

        ``cluster``: ``url`` is any one node of a Redis Cluster; the client finds the others
        and sends each command to the node serving its keys' slot (following MOVED/ASK).
        ``max_connections``: connections of this process to (a single-node) Redis.
        """
        fail_fast: dict[str, Any] = {
            "socket_timeout": timeout,
            "socket_connect_timeout": timeout,
            "retry": Retry(NoBackoff(), 0),
            "health_check_interval": 0,
        }
        client: Redis | RedisCluster
        if cluster:
            # Per node, as many connections as requests in flight, like the single-node pool:
            # redis-py's cluster default (100) fails the 101st concurrent command at once.
            client = FailFastCluster.from_url(url, max_connections=2**31, **fail_fast)
        else:
            # A bounded pool where a request waits for a free connection (up to 10 timeouts)
            # instead of failing: redis-py's default pool refuses the 101st concurrent
            # command at once, which under load turned into 503s while Redis was idle.
            pool = BlockingConnectionPool.from_url(
                url, max_connections=max_connections, timeout=10 * timeout, **fail_fast
            )
            client = Redis(connection_pool=pool)
        fast = (
            PipelinedClient(url, timeout) if not cluster and PipelinedClient.serves(url) else None
        )
        return cls(client, log_cap, retention_seconds, max_entry_bytes, fast)

    async def close(self) -> None:
        if self.fast is not None:
            self.fast.close()
        await self.client.aclose()

    async def run_script(self, script: AsyncScript, keys: list[str], args: list[Any]) -> Any:
        """A script of ``lua/`` on the hot path's connection (loaded first if Redis lost it)."""
        if self.fast is None:
            return await script(keys=keys, args=args)
        try:
            return await self.fast.call("EVALSHA", script.sha, len(keys), *keys, *args)
        except NoScriptError:
            await self.fast.call("SCRIPT", "LOAD", script.script)
            return await self.fast.call("EVALSHA", script.sha, len(keys), *keys, *args)

    async def ping(self) -> bool:
        """Whether Redis answers: on a cluster, every primary (each serves some policies)."""
        if isinstance(self.client, RedisCluster):
            return bool(await self.client.ping(target_nodes=RedisCluster.PRIMARIES))
        return bool(await self.client.ping())

    async def out_of_memory(self) -> bool:
        """Whether Redis (any primary of a cluster) has reached its ``maxmemory``: it then
        refuses every write."""
        if isinstance(self.client, RedisCluster):
            replies = await self.client.info("memory", target_nodes=RedisCluster.PRIMARIES)
            infos = list(replies.values()) if "used_memory" not in replies else [replies]
        else:
            infos = [await self.client.info("memory")]
        return any(
            0 < int(info.get("maxmemory", 0)) <= int(info.get("used_memory", 0)) for info in infos
        )

    # -- policies ------------------------------------------------------------------------------

    async def create_policy(self, config: PolicyConfig) -> bool:
        """Store a new policy with its initial model; ``False`` if the name is taken."""
        keys = PolicyKeys(config.name)
        document, fields = config.to_json(), initial_fields(config)  # may fail: before any write
        await self.client.sadd(POLICY_INDEX, config.name)  # first, so no policy is unindexed
        created = await self._create(
            keys=[keys.config, keys.model, keys.counters],
            args=[document, uuid.uuid4().hex, *fields],
        )
        await self.client.incr(POLICY_REVISION)
        return bool(created)

    async def update_config(self, config: PolicyConfig) -> None:
        """Replace the settings of an existing policy; every process rereads them at its next
        model refresh (the model's ``revision`` moves)."""
        keys = PolicyKeys(config.name)
        if not await self._update(keys=[keys.config, keys.model], args=[config.to_json()]):
            raise PolicyNotFoundError(config.name)
        await self.client.incr(POLICY_REVISION)

    async def get_config(self, name: str) -> PolicyConfig | None:
        text = await self.client.get(PolicyKeys(name).config)
        return None if text is None else PolicyConfig.from_json(text)

    async def migrate_models(self) -> int:
        """Bring every model written by an earlier layout to the current one (see
        ``lua/migrate.lua``); how many were migrated."""
        names = [text(name) for name in await self.client.smembers(POLICY_INDEX)]
        return sum([int(await self._migrate(keys=[PolicyKeys(name).model])) for name in names])

    async def list_policies(self) -> list[tuple[PolicyConfig, int]]:
        """Every policy with its model version, by name, in two round trips."""
        names = sorted(text(n) for n in await self.client.smembers(POLICY_INDEX))
        pipe = self.client.pipeline(transaction=False)
        for name in names:
            keys = PolicyKeys(name)
            pipe.get(keys.config)
            pipe.hget(keys.model, "version")
        replies = await pipe.execute()
        return [
            (PolicyConfig.from_json(config), int(version))
            for config, version in zip(replies[::2], replies[1::2], strict=True)
            if config is not None and version is not None  # indexed, not (or no more) created
        ]

    async def policies_revision(self) -> int:
        return int(await self.client.get(POLICY_REVISION) or 0)

    async def take_sweep_soon(self) -> list[str]:
        """The policies to visit at once (and off the list)."""
        names = await self.client.spop(SWEEP_SOON, 10_000)
        return [text(name) for name in names or []]

    async def hold_sweeper_lock(self, token: str, seconds: float) -> bool:
        """Whether this process (``token``) holds the sweeper lock for the next ``seconds``."""
        held = await self._sweeper_lock(keys=[SWEEPER_LOCK], args=[token, int(seconds * 1000)])
        return bool(held)

    async def delete_policy(self, name: str) -> bool:
        keys = PolicyKeys(name)
        deleted = await self.client.delete(
            keys.config,
            keys.model,
            keys.counters,
            keys.pending,
            keys.log,
            keys.pending_data,
            keys.pending_sums,
        )
        await self.client.srem(POLICY_INDEX, name)
        await self.client.incr(POLICY_REVISION)
        return bool(deleted)

    async def reset_policy(self, config: PolicyConfig) -> int:
        """Back to the initial model; returns the new version."""
        keys = PolicyKeys(config.name)
        version = await self._reset(
            keys=[
                keys.model,
                keys.pending,
                keys.counters,
                keys.log,
                keys.pending_data,
                keys.pending_sums,
            ],
            args=[uuid.uuid4().hex, self.log_cap, *initial_fields(config)],
        )
        if int(version) < 0:
            raise PolicyNotFoundError(config.name)
        return int(version)

    # -- the learned model ---------------------------------------------------------------------

    async def model_version(self, name: str) -> tuple[int, str, int] | None:
        """The model's (version, epoch, revision): a new epoch means a reset or a re-created
        policy, a new revision changed settings (:meth:`update_config`)."""
        key, fields = PolicyKeys(name).model, ["version", "epoch", "revision"]
        if self.fast is None:
            version, epoch, revision = await self.client.hmget(key, fields)
        else:
            version, epoch, revision = await self.fast.call("HMGET", key, *fields)
        if version is None:
            return None
        return int(version), text(epoch), int(revision or 0)

    async def arm_statistics(self, config: PolicyConfig) -> tuple[int, np.ndarray, np.ndarray]:
        """(version, n, reward_sum): the model version and the learned count and reward sum per
        arm."""
        version, n, s = await self.client.hmget(
            PolicyKeys(config.name).model, ["version", *ARM_STATISTICS]
        )
        if version is None:
            raise PolicyNotFoundError(config.name)
        return int(version), unpack(raw(n), (config.n_arms,)), unpack(raw(s), (config.n_arms,))

    async def load_model(self, config: PolicyConfig) -> LearnedModel | None:
        reply = await self.client.hgetall(PolicyKeys(config.name).model)
        fields = {raw(key): raw(value) for key, value in reply.items()}
        if not fields:
            return None
        return LearnedModel(
            version=int(fields[b"version"]),
            epoch=text(fields[b"epoch"]),
            revision=int(fields.get(b"revision", b"0")),
            arrays=state_from_fields(fields, state_names(config)),
        )

    # -- decisions and rewards -----------------------------------------------------------------

    async def record_decision(
        self,
        config: PolicyConfig,
        event_id: str,
        arm: int,
        x: np.ndarray | None,
        decision: dict[str, Any],
        deferred: bool = False,
    ) -> dict[str, Any] | None:
        """Store the event, its deadline and its log entry in one atomic step; a ``deferred``
        event awaits no reward until :meth:`activate`. The log keeps the whole ``decision``; the
        event keeps it without its ``context`` (what a repeated decide answers).

        Returns ``None`` for a new event, or the decision already stored under ``event_id``.
        """
        keys = PolicyKeys(config.name)
        wait_ms = int(config.reward_wait_seconds * 1000)
        answer = json_bytes({key: value for key, value in decision.items() if key != "context"})
        entry = answer  # the answer and, last, the context: one encoding of each part
        if "context" in decision:
            entry = answer[:-1] + b',"context":' + json_bytes(decision["context"]) + b"}"
        if len(entry) > self.max_entry_bytes:
            raise EntryTooLargeError(len(entry), self.max_entry_bytes)
        result = await self.run_script(
            self._decide,
            keys=[
                keys.model,
                keys.event(event_id),
                keys.pending,
                keys.log,
                keys.counters,
                keys.pending_data,
            ],
            args=[
                event_id,
                arm,
                b"" if x is None else pack(x),
                wait_ms,
                wait_ms + self.retention_ms,
                answer,
                entry,
                self.log_cap,
                "1" if deferred else "0",
                config.reward_aggregation,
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
        """Join ``reward`` to its event; learn it if it is the first within the reward wait
        (or, if the event was decided with reward aggregation ``sum``, add it to the rewards
        learned at the deadline).

        Returns the outcome and, unless the event is unknown, the index of its arm.
        """
        keys = PolicyKeys(name)
        result = await self.run_script(
            self._reward,
            keys=[
                keys.model,
                keys.event(event_id),
                keys.pending,
                keys.log,
                keys.counters,
                keys.pending_data,
                keys.pending_sums,
            ],
            args=[event_id, json_number(reward), self.log_cap, json.dumps(event_id)],
        )
        status: RewardStatus | Literal["unknown", "missing"] = text(result[0])  # type: ignore[assignment]
        if status == "missing":
            raise PolicyNotFoundError(name)
        if status == "unknown":
            return "unknown", None
        return status, int(result[2])

    async def activate(self, name: str, event_id: str) -> ActivateStatus:
        """Await the reward of a decision made with deferred activation (see activate.lua)."""
        keys = PolicyKeys(name)
        status = text(
            await self._activate(
                keys=[
                    keys.model,
                    keys.event(event_id),
                    keys.pending,
                    keys.counters,
                    keys.pending_data,
                ],
                args=[event_id],
            )
        )
        if status == "missing":
            raise PolicyNotFoundError(name)
        if status == "activated":
            await self.client.sadd(SWEEP_SOON, name)
        return status  # type: ignore[return-value]

    async def remember_slots(
        self, config: PolicyConfig, epoch: str, event_id: str, slot_ids: list[str]
    ) -> None:
        """Keep the slot ids of a multi-slot rank as long as its events live (the first rank's,
        if the eventId comes again), for the policy's current ``epoch`` only: a reset or a new
        policy of the same name never sees them."""
        ttl_ms = int(config.reward_wait_seconds * 1000) + self.retention_ms
        key = PolicyKeys(config.name).slots(epoch, event_id)
        await self.client.set(key, json.dumps(slot_ids), px=ttl_ms, nx=True)

    async def remembered_slots(self, name: str, epoch: str, event_id: str) -> list[str] | None:
        slots = await self.client.get(PolicyKeys(name).slots(epoch, event_id))
        return None if slots is None else list(json.loads(slots))

    async def record_step(
        self,
        config: PolicyConfig,
        event_id: str,
        session_id: str,
        arm: int,
        state: int,
        decision: dict[str, Any],
    ) -> StepRecord:
        """Store one step of a session (the event, the session's progress, the log entry) in one
        atomic step, if the session is ready for it (see ``lua/step_decide.lua``)."""
        keys = PolicyKeys(config.name)
        wait_ms = int(config.reward_wait_seconds * 1000)
        result = await self.run_script(
            self._step_decide,
            keys=[
                keys.model,
                keys.event(event_id),
                keys.pending,
                keys.log,
                keys.counters,
                keys.session(session_id),
                keys.pending_data,
            ],
            args=[
                event_id,
                arm,
                state,
                wait_ms,
                wait_ms + self.retention_ms,
                json_bytes(decision),
                self.log_cap,
            ],
        )
        outcome = text(result[0])
        if outcome == "missing":
            raise PolicyNotFoundError(config.name)
        if outcome in ("ok", "exists"):
            return StepRecord(outcome, json.loads(result[-1]))  # type: ignore[arg-type]
        return StepRecord(outcome, {"detail": text(result[1])})  # type: ignore[arg-type]

    async def record_step_reward(
        self, name: str, event_id: str, reward: float, next_state: int | None
    ) -> tuple[RewardStatus | Literal["unknown", "conflict"], int | None, str]:
        """Join a step's reward and transition (``next_state=None``: the session is done) to its
        decision, and learn it if it is the first within the reward wait.

        Returns the outcome, the arm's index (unless unknown) and, for a conflict, what was
        reported before as ``"<reward> <next state or -1>"``.
        """
        keys = PolicyKeys(name)
        result = await self.run_script(
            self._step_reward,
            keys=[
                keys.model,
                keys.event(event_id),
                keys.pending,
                keys.log,
                keys.counters,
                keys.pending_data,
            ],
            args=[
                event_id,
                json_number(reward),
                -1 if next_state is None else next_state,
                self.log_cap,
                json.dumps(event_id),
            ],
        )
        status = text(result[0])
        if status == "missing":
            raise PolicyNotFoundError(name)
        if status == "unknown":
            return "unknown", None, ""
        if status == "conflict":
            return "conflict", None, text(result[1])
        return status, int(result[2]), ""  # type: ignore[return-value]

    async def session(self, name: str, session_id: str) -> dict[str, str] | None:
        """The session's fields, or ``None`` if there is no such session in the current epoch."""
        keys = PolicyKeys(name)
        fields = await self.client.hgetall(keys.session(session_id))
        epoch = await self.client.hget(keys.model, "epoch")
        if not fields or epoch is None or fields.get(b"epoch") != epoch:
            return None
        return {text(key): text(value) for key, value in fields.items()}

    async def apply_default_rewards(
        self, config: PolicyConfig, batch: int
    ) -> tuple[int, int, float | None]:
        """Learn the default reward for up to ``batch`` decisions past their reward wait.

        Returns (defaults applied, events taken off the pending set, seconds until the next
        pending decision is due or ``None`` if none is pending); fewer taken than ``batch``
        means none is left due.
        """
        keys = PolicyKeys(config.name)
        applied, taken, next_ms = await self._expire(
            keys=[
                keys.model,
                keys.pending,
                keys.log,
                keys.counters,
                keys.pending_data,
                keys.pending_sums,
            ],
            args=[keys.event_prefix, json_number(config.default_reward), self.log_cap, batch],
        )
        return int(applied), int(taken), None if next_ms < 0 else next_ms / 1000

    # -- reading back --------------------------------------------------------------------------

    async def counters(self, name: str) -> dict[str, int]:
        counts = await self.client.hgetall(PolicyKeys(name).counters)
        return {text(key): int(value) for key, value in counts.items()}

    async def pending_count(self, name: str) -> int:
        return int(await self.client.zcard(PolicyKeys(name).pending))

    async def log_entries(
        self, name: str, start: str = "-", chunk: int = 1000
    ) -> AsyncIterator[tuple[str, str, dict[str, Any]]]:
        """The log from stream id ``start`` on, oldest first, as ``(entry id, type, data)``,
        read ``chunk`` entries at a time."""
        key = PolicyKeys(name).log
        while True:
            entries = await self.client.xrange(key, min=start, max="+", count=chunk) or []
            for entry_id, fields in entries:
                assert fields is not None
                yield text(entry_id), text(fields[b"type"]), json.loads(fields[b"data"])
            if len(entries) < chunk:
                return
            start = "(" + text(entries[-1][0])

    async def events(
        self, name: str, event_ids: list[str], fields: tuple[str, ...]
    ) -> list[dict[str, str]]:
        """The ``fields`` of each event still kept (an empty dict for one gone), in one round
        trip."""
        keys = PolicyKeys(name)
        pipe = self.client.pipeline(transaction=False)
        for event_id in event_ids:
            pipe.hmget(keys.event(event_id), list(fields))
        replies = await pipe.execute()
        return [
            {field: text(value) for field, value in zip(fields, values, strict=True) if value}
            for values in replies
        ]

    async def awaits_outcome(self, name: str, event_id: str) -> bool:
        """Whether the decision ``event_id`` has no outcome in the log yet: it awaits its reward
        or its default, or it is a deferred decision not activated."""
        keys = PolicyKeys(name)
        pipe = self.client.pipeline(transaction=False)
        pipe.zscore(keys.pending, event_id)
        pipe.hget(keys.event(event_id), "state")
        pending, state = await pipe.execute()
        return pending is not None or state == b"inactive"
