"""The default-reward sweeper: decisions left without a reward learn the policy's default reward
once their reward wait has passed.

Every API process runs one, but one at a time does the work: the holder of a lock in Redis,
renewed at each round (another process takes over within a few rounds if the holder dies). The
holder keeps, per policy, when its next pending decision is due (the expire script says), and
visits a policy only then: a policy with nothing pending is visited again after its reward wait
at the latest (any decision made meanwhile is due no sooner), and after :data:`MAX_IDLE_SECONDS`
at the most; an activated deferred decision, which keeps the deadline it was ranked with, asks
for a visit at the next round. So idle policies cost two commands per round, whatever their
number; the list of policies is read again only when it changes (a revision counter moves).
The expire script claims each due decision exactly once, so even two sweepers could never apply
one twice.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
import uuid

from app import metrics
from app.policy_config import PolicyConfig
from app.settings import Settings
from app.store.redis_store import RedisStore

log = logging.getLogger("sdm.sweeper")

#: The longest a policy goes unvisited.
MAX_IDLE_SECONDS = 30.0
#: Rounds a holder's lock outlives it by: a successor takes over after that many rounds.
LOCK_ROUNDS = 4


class Sweeper:
    def __init__(self, store: RedisStore, settings: Settings) -> None:
        self.store, self.settings = store, settings
        self.token = uuid.uuid4().hex
        self.revision: int | None = None
        self.policies: dict[str, PolicyConfig] = {}
        #: ``time.monotonic()`` at which each policy is next visited.
        self.next_visit: dict[str, float] = {}

    async def run(self, stop: asyncio.Event) -> None:
        """Sweep every ``sweep_interval_seconds`` until ``stop`` is set.

        A flag, not task cancellation, ends the loop: on Python 3.11 ``asyncio.wait_for`` inside
        redis-py can swallow a cancellation that lands as a command completes.
        """
        while not stop.is_set():
            try:
                await self.sweep()
            except Exception:  # Redis down or a transient fault: try again next round
                log.warning("default-reward sweep failed; retrying", exc_info=True)
                self.next_visit.clear()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(self.settings.sweep_interval_seconds):
                    await stop.wait()

    async def sweep(self) -> int:
        """One round: the default rewards due now, if this process holds the lock; how many."""
        lock_seconds = LOCK_ROUNDS * self.settings.sweep_interval_seconds
        if not await self.store.hold_sweeper_lock(self.token, lock_seconds):
            self.next_visit.clear()  # another process sweeps; start afresh if this one takes over
            return 0
        revision = await self.store.policies_revision()
        if revision != self.revision:
            self.policies = {config.name: config for config, _ in await self.store.list_policies()}
            self.revision = revision
        for name in await self.store.take_sweep_soon():
            self.next_visit[name] = 0.0
        total = 0
        for name, config in self.policies.items():
            if self.next_visit.get(name, 0.0) <= time.monotonic():
                total += await self.visit(config)
        return total

    async def visit(self, config: PolicyConfig) -> int:
        total, batch = 0, self.settings.sweep_batch
        while True:
            applied, taken, next_due = await self.store.apply_default_rewards(config, batch)
            total += applied
            if taken < batch:
                break
        if total:
            metrics.DEFAULTED.labels(policy=config.name).inc(total)
        wait = config.reward_wait_seconds if next_due is None else next_due
        self.next_visit[config.name] = time.monotonic() + min(wait, MAX_IDLE_SECONDS)
        return total
