"""Time series of every policy, for the dashboard: snapshots of the counters the hot paths keep
anyway, taken by one process at a time, in per-minute buckets with a bounded retention.

Decide and reward do no extra work for this: they already count decisions, reward outcomes and
each arm's learned ``n`` and ``reward_sum`` (``sdm:{name}:counters`` and ``sdm:{name}:model``).
A :class:`Sampler` runs in every API process; the one holding the lock ``sdm:timeseries:lock``
(the sweeper's lock script, on a key of its own) reads those two hashes of every policy every
``SDM_TIMESERIES_INTERVAL_SECONDS`` in one pipeline and writes, per policy, the latest snapshot
of the current bucket into one sorted set, scored by the bucket's start::

    sdm:{name}:series     zset    one JSON snapshot per bucket (the last taken in it): the
                                  counters, each arm's decisions, n, reward_sum and batch
                                  statistics, cumulative since the policy's epoch began; older
                                  than SDM_TIMESERIES_RETENTION_SECONDS trimmed at each write,
                                  and the key expires that long after its last write

A series is then differences of snapshots (:func:`series_points`). What the learned means'
intervals need beyond ``n`` and ``reward_sum`` comes from the same differences: each sample's
new rewards of an arm form a batch, and the spread of the batch means (the weighted batch-means
estimator, ``sum_b n_b (m_b - m)^2 / (B - 1)``, unbiased for the reward variance with i.i.d.
rewards of any batch sizes) gives a 95% normal interval on the mean.

Memory per policy: at most ``retention / bucket`` snapshots (1,440 a day at the defaults) of
about ``550 + 62 K`` bytes in Redis with ``K`` arms (1.05 MB a day for 3 arms, measured by
``benchmarks/service.py --sampler-only``); the arm columns are kept
for policies of at most ``SDM_TIMESERIES_MAX_ARMS`` arms (totals only beyond). A deleted
policy's series expires after the retention; one re-created under the same name starts a new
epoch and never shows the old.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import logging
import math
import uuid
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from app.policy_config import PolicyConfig
from app.store.redis_store import (
    ARM_STATISTICS,
    PolicyKeys,
    RedisStore,
    load_script,
    text,
    unpack,
)
from sdm_core.learner import Z_95

log = logging.getLogger("sdm.timeseries")

LOCK = "sdm:timeseries:lock"
#: Rounds the holder's lock outlives it by (as the sweeper's).
LOCK_ROUNDS = 4
#: The counters of ``sdm:{name}:counters`` a snapshot keeps.
COUNTERS = (
    "decisions",
    "accepted",
    "duplicate",
    "late",
    "unknown",
    "defaulted",
    "inactive",
    "sessions",
    "sessions_done",
    "sessions_abandoned",
)


class SeriesSettings(BaseSettings):
    """The time series' knobs, ``SDM_TIMESERIES_<NAME>`` in the environment."""

    model_config = SettingsConfigDict(env_prefix="SDM_TIMESERIES_", frozen=True)

    interval_seconds: float = Field(
        5.0, ge=0, description="How often the counters are sampled; 0: no time series."
    )
    bucket_seconds: int = Field(60, ge=1, description="Width of one bucket of the series.")
    retention_seconds: int = Field(86_400, ge=1, description="How long buckets are kept.")
    max_arms: int = Field(
        50, ge=1, description="Policies with more arms keep totals only, no per-arm series."
    )


def series_key(name: str) -> str:
    return f"{PolicyKeys(name).prefix}:series"


@dataclass
class Snapshot:
    """A policy's cumulative figures at time ``t`` (the Redis server's clock) in one epoch."""

    t: float
    epoch: str
    version: int
    counters: dict[str, int]
    #: Decisions, learned count and reward sum per arm; ``q`` and ``b``: the sum over batches
    #: of ``delta_s^2 / delta_n`` and the number of batches (see the module docstring).
    arm_decisions: list[int]
    n: list[float]
    s: list[float]
    q: list[float]
    b: list[int]
    total_n: float
    total_s: float
    #: When the counters last moved (the policy's last activity), and the time of the snapshot
    #: of the previous bucket in this epoch (``None``: the first, so its differences are from
    #: zero); a later sample in the same bucket replaces this one and keeps its ``previous``.
    active: float | None
    previous: float | None

    def to_json(self) -> str:
        return json.dumps(
            {
                "t": self.t,
                "epoch": self.epoch,
                "version": self.version,
                "c": self.counters,
                "d": self.arm_decisions,
                "n": self.n,
                "s": self.s,
                "q": self.q,
                "b": self.b,
                "N": self.total_n,
                "S": self.total_s,
                "active": self.active,
                "prev": self.previous,
            },
            separators=(",", ":"),
        )

    @classmethod
    def from_json(cls, data: bytes | str) -> Snapshot:
        d = json.loads(data)
        return cls(
            t=d["t"],
            epoch=d["epoch"],
            version=d["version"],
            counters=d["c"],
            arm_decisions=d["d"],
            n=d["n"],
            s=d["s"],
            q=d["q"],
            b=d["b"],
            total_n=d["N"],
            total_s=d["S"],
            active=d["active"],
            previous=d["prev"],
        )

    def same_counts(self, other: Snapshot) -> bool:
        return (
            self.epoch == other.epoch
            and self.counters == other.counters
            and self.total_n == other.total_n
            and self.total_s == other.total_s
        )


def next_snapshot(
    previous: Snapshot | None,
    t: float,
    epoch: str,
    version: int,
    counters: dict[str, int],
    arm_decisions: list[int],
    n: np.ndarray,
    s: np.ndarray,
    with_arms: bool,
) -> Snapshot:
    """The snapshot at ``t`` following ``previous`` (``None``, or of another epoch: the first)."""
    if previous is not None and (previous.epoch != epoch or previous.total_n > float(n.sum())):
        previous = None  # a reset (or a re-created policy): start afresh
    K = len(n)
    prev_n = np.array(previous.n if previous and previous.n else np.zeros(K))
    prev_s = np.array(previous.s if previous and previous.s else np.zeros(K))
    q = np.array(previous.q if previous and previous.q else np.zeros(K))
    b = np.array(previous.b if previous and previous.b else np.zeros(K, dtype=np.int64))
    if with_arms:
        dn, ds = n - prev_n, s - prev_s
        new = dn > 0
        q[new] += ds[new] ** 2 / dn[new]
        b[new] += 1
    snapshot = Snapshot(
        t=t,
        epoch=epoch,
        version=version,
        counters={key: counters.get(key, 0) for key in COUNTERS if counters.get(key, 0)},
        arm_decisions=arm_decisions if with_arms else [],
        n=n.tolist() if with_arms else [],
        s=s.tolist() if with_arms else [],
        q=q.tolist() if with_arms else [],
        b=b.astype(int).tolist() if with_arms else [],
        total_n=float(n.sum()),
        total_s=float(s.sum()),
        active=None if previous is None else previous.active,
        previous=None if previous is None else previous.t,
    )
    if previous is None:
        snapshot.active = t if snapshot.counters or snapshot.total_n else None
    elif not snapshot.same_counts(previous):
        snapshot.active = t
    return snapshot


#: A policy's ``HGETALL`` of its counters and ``HMGET`` of version, epoch, n and reward_sum.
LiveReply = tuple[dict[bytes, bytes], list[bytes | None]]


def parse_live(
    config: PolicyConfig, reply: LiveReply
) -> tuple[dict[str, int], tuple[int, str, np.ndarray, np.ndarray] | None]:
    """The counters and (version, epoch, n, reward_sum) of a :data:`LiveReply` (``None``: the
    policy was deleted meanwhile, or its arrays are not this config's shape)."""
    counts, (version, epoch, n, s) = reply
    counters = {text(key): int(value) for key, value in counts.items()}
    if version is None or epoch is None or n is None or s is None:
        return counters, None
    try:
        arms = unpack(n, (config.n_arms,)), unpack(s, (config.n_arms,))
    except ValueError:  # the config changed meanwhile: next round
        return counters, None
    return counters, (int(version), text(epoch), *arms)


class SeriesStore:
    """Reads and writes of the series (and the lock), beside the service's :class:`RedisStore`."""

    def __init__(self, store: RedisStore, settings: SeriesSettings) -> None:
        self.store, self.settings = store, settings
        self.client = store.client
        self._lock = self.client.register_script(load_script("sweeper_lock"))

    async def hold_lock(self, token: str, seconds: float) -> bool:
        held = await self._lock(keys=[LOCK], args=[token, int(seconds * 1000)])
        return bool(held)

    async def server_time(self) -> float:
        seconds, microseconds = await self.client.time()
        return float(seconds) + microseconds / 1e6

    async def read_live(self, configs: list[PolicyConfig]) -> list[LiveReply]:
        """Each policy's counters and model figures as Redis answered them, in one round trip
        (compared as they are with the previous round's before anything is parsed)."""
        pipe = self.client.pipeline(transaction=False)
        for config in configs:
            keys = PolicyKeys(config.name)
            pipe.hgetall(keys.counters)
            pipe.hmget(keys.model, ["version", "epoch", *ARM_STATISTICS])  # vectors, whole
        replies = await pipe.execute()
        return list(zip(replies[::2], replies[1::2], strict=True))

    async def latest(self, names: list[str]) -> list[Snapshot | None]:
        """Each policy's latest stored snapshot, in one round trip."""
        pipe = self.client.pipeline(transaction=False)
        for name in names:
            pipe.zrange(series_key(name), -1, -1)
        replies = await pipe.execute()
        return [Snapshot.from_json(reply[0]) if reply else None for reply in replies]

    async def write(self, snapshots: dict[str, Snapshot]) -> None:
        """Each snapshot as its bucket's, older buckets trimmed, in one round trip."""
        bucket, retention = self.settings.bucket_seconds, self.settings.retention_seconds
        pipe = self.client.pipeline(transaction=False)
        for name, snapshot in snapshots.items():
            key, start = series_key(name), int(snapshot.t // bucket) * bucket
            pipe.zremrangebyscore(key, start, start)
            pipe.zadd(key, {snapshot.to_json(): start})
            pipe.zremrangebyscore(key, "-inf", f"({start - retention}")
            pipe.expire(key, retention + bucket)
        await pipe.execute()

    async def snapshots(self, name: str, since: float | None = None) -> list[Snapshot]:
        """The stored snapshots, oldest first; with ``since``, from the bucket before it on (the
        baseline of the first difference)."""
        key = series_key(name)
        replies: list[Any]
        if since is None:
            replies = await self.client.zrange(key, 0, -1)
        else:
            start = int(since // self.settings.bucket_seconds) * self.settings.bucket_seconds
            pipe = self.client.pipeline(transaction=False)
            pipe.zrevrangebyscore(key, f"({start}", "-inf", start=0, num=1)
            pipe.zrangebyscore(key, start, "+inf")
            before, after = await pipe.execute()
            replies = [*before, *after]
        return [Snapshot.from_json(reply) for reply in replies if isinstance(reply, bytes)]


class Sampler:
    """Takes every policy's snapshot every ``interval_seconds`` while this process holds the
    lock (see the module docstring)."""

    def __init__(self, store: RedisStore, settings: SeriesSettings) -> None:
        self.series = SeriesStore(store, settings)
        self.store, self.settings = store, settings
        self.token = uuid.uuid4().hex
        self.revision: int | None = None
        self.policies: list[PolicyConfig] = []
        #: The last snapshot of each policy, as written (read back when taking over), and the
        #: replies it was made from (an idle policy's are the same: nothing to parse).
        self.last: dict[str, Snapshot] = {}
        self.replies: dict[str, LiveReply] = {}

    async def run(self, stop: asyncio.Event) -> None:
        """Sample until ``stop`` is set (a flag, as the sweeper's loop; see there)."""
        interval = self.settings.interval_seconds
        if interval <= 0:
            return
        while not stop.is_set():
            try:
                await self.sample()
            except Exception:  # Redis down or a transient fault: try again next round
                log.warning("time-series sample failed; retrying", exc_info=True)
                self.last.clear()
                self.replies.clear()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(interval):
                    await stop.wait()

    async def sample(self) -> int:
        """One round, if this process holds the lock: how many snapshots were written."""
        interval = self.settings.interval_seconds
        if not await self.series.hold_lock(self.token, LOCK_ROUNDS * interval):
            self.last.clear()  # another process samples; read back its snapshots on takeover
            self.replies.clear()
            self.revision = None
            return 0
        revision = await self.store.policies_revision()
        if revision != self.revision:
            self.policies = [config for config, _ in await self.store.list_policies()]
            names = {config.name for config in self.policies}
            self.last = {name: snap for name, snap in self.last.items() if name in names}
            self.replies = {name: r for name, r in self.replies.items() if name in names}
            self.revision = revision
        unknown = [config.name for config in self.policies if config.name not in self.last]
        if unknown:
            for name, found in zip(unknown, await self.series.latest(unknown), strict=True):
                if found is not None:
                    self.last[name] = found
        now = await self.series.server_time()
        live = await self.series.read_live(self.policies)
        bucket = self.settings.bucket_seconds
        written: dict[str, Snapshot] = {}
        replies: dict[str, LiveReply] = {}
        for config, reply in zip(self.policies, live, strict=True):
            previous = self.last.get(config.name)
            if previous is not None and previous.t < config.created_at:
                previous = None  # a policy deleted and made again under this name
            if previous is not None and self.replies.get(config.name) == reply:
                # Idle since its last snapshot: nothing to parse; in a new bucket, the same
                # figures again (the charts show the quiet minutes as zeros).
                if previous.t // bucket != now // bucket:
                    written[config.name] = dataclasses.replace(previous, t=now, previous=previous.t)
                    replies[config.name] = reply
                continue
            counters, model = parse_live(config, reply)
            if model is None:
                continue
            version, epoch, n, s = model
            K = config.n_arms
            arm_decisions = [counters.get(f"decisions:{k}", 0) for k in range(K)]
            snapshot = next_snapshot(
                previous,
                now,
                epoch,
                version,
                counters,
                arm_decisions,
                n,
                s,
                with_arms=self.settings.max_arms >= K,
            )
            if previous is not None and previous.t // bucket == now // bucket:
                if snapshot.same_counts(previous):
                    continue  # nothing new in this bucket: keep its snapshot
                # This one replaces the bucket's snapshot: it follows what that one followed.
                snapshot.previous = previous.previous if snapshot.previous is not None else None
            written[config.name] = snapshot
            replies[config.name] = reply
        if written:
            await self.series.write(written)
            self.last.update(written)
            self.replies.update(replies)
        return len(written)


# -- reading a series back ------------------------------------------------------------------------


def _rate(count: float, seconds: float) -> float:
    """Per minute."""
    return 60.0 * count / seconds if seconds > 0 else 0.0


def _ratio(numerator: float, denominator: float) -> float | None:
    return numerator / denominator if denominator > 0 else None


def arm_interval(n: float, s: float, q: float, b: int) -> tuple[float | None, float | None]:
    """A 95% normal interval on the mean reward ``s / n`` from the batch statistics (``None``
    with fewer than two batches)."""
    if n <= 0 or b < 2:
        return None, None
    variance = max(q - s * s / n, 0.0) / (b - 1)
    half = Z_95 * math.sqrt(variance / n)
    return s / n - half, s / n + half


def series_points(
    snapshots: list[Snapshot], config: PolicyConfig, bucket_seconds: int
) -> list[dict[str, Any]]:
    """One point per bucket: what happened in it (counts, and rates per minute over the time
    since the previous snapshot) and where the learned means stood at its end."""
    snapshots = [snap for snap in snapshots if snap.t >= config.created_at]
    points: list[dict[str, Any]] = []
    before: Snapshot | None = None
    for snap in snapshots:
        if before is not None and before.epoch != snap.epoch:
            before = None
        if before is None and snap.previous is not None:
            before = snap  # the first kept snapshot of a longer series: only a baseline
            continue
        start_t = max(snap.t - bucket_seconds, config.created_at) if before is None else before.t
        seconds = max(snap.t - start_t, 1e-9)
        c0 = {} if before is None else before.counters

        def delta(key: str, c0: dict[str, int] = c0, snap: Snapshot = snap) -> int:
            return snap.counters.get(key, 0) - c0.get(key, 0)

        counts = {key: delta(key) for key in COUNTERS}
        learned = snap.total_n - (0.0 if before is None else before.total_n)
        reward = snap.total_s - (0.0 if before is None else before.total_s)
        ended = counts["sessions_done"] + counts["sessions_abandoned"]
        point: dict[str, Any] = {
            "t": snap.t,
            "bucket": int(snap.t // bucket_seconds) * bucket_seconds,
            "seconds": seconds,
            **counts,
            "learned": learned,
            "reward": reward,
            "per_minute": {
                key: _rate(counts[key], seconds)
                for key in ("decisions", "accepted", "late", "defaulted")
            },
            "reward_per_decision": _ratio(reward, learned),
            "model_version": snap.version,
        }
        if config.observes == "state":
            point["return_per_session"] = _ratio(reward, ended)
        if snap.n:
            d0 = (
                [0] * len(snap.arm_decisions)
                if before is None or not before.n
                else before.arm_decisions
            )
            decided = [d - p for d, p in zip(snap.arm_decisions, d0, strict=True)]
            total = sum(decided)
            intervals = [
                arm_interval(n, s, q, b)
                for n, s, q, b in zip(snap.n, snap.s, snap.q, snap.b, strict=True)
            ]
            point["arms"] = {
                "share": [d / total if total else None for d in decided],
                "mean": [s / n if n > 0 else None for n, s in zip(snap.n, snap.s, strict=True)],
                "low": [low for low, _ in intervals],
                "high": [high for _, high in intervals],
                "n": snap.n,
            }
        points.append(point)
        before = snap
    return points
