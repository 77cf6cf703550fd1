"""Decisions and rewards: the service's hot paths, on a per-process cache of each policy.

Each API process keeps the ``sdm_core`` policy of every policy it serves, rebuilt from Redis
when the model version there has moved on. The version is checked at most every
``model_refresh_seconds``, so a decision costs one Redis round trip (the atomic write of the
event), and a process decides with a model at most that old. Rewards are applied in Redis by
one atomic script each; default rewards by the sweeper (:mod:`app.sweeper`).
"""

from __future__ import annotations

import asyncio
import hashlib
import logging
import time
import uuid
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from redis.exceptions import RedisError

from app import metrics
from app.errors import ProblemError, bad_input, redis_unavailable, storage_unavailable
from app.featurize import context_vector
from app.policy_config import PolicyConfig
from app.schemas import DecideRequest, DecideResponse
from app.settings import Settings
from app.store.redis_store import (
    EntryTooLargeError,
    PolicyNotFoundError,
    RedisStore,
    RewardStatus,
)
from sdm_core.learner import BoolArray, Decision, DiscretePolicy, FloatArray, sample_index

log = logging.getLogger("sdm.engine")


class EventDraw:
    """The uniform number of one decision, derived from its event id (the same id, the same
    draw: on the same model version, the same event id gives the same decision)."""

    def __init__(self, event_id: str) -> None:
        digest = hashlib.blake2b(event_id.encode(), digest_size=8).digest()
        self.u = int.from_bytes(digest, "big") / 2.0**64

    def random(self) -> float:
        return self.u


@dataclass
class CachedPolicy:
    config: PolicyConfig
    policy: DiscretePolicy
    version: int
    epoch: str
    revision: int
    checked_at: float
    #: When a reward last found the config current (its model may be older: rewards do not
    #: read it). 0: never.
    config_checked_at: float = 0.0
    #: A context-free policy's distribution over all arms, computed once per model version
    #: (it is the same for every decision until the model moves).
    free_probabilities: FloatArray | None = None

    def select(self, x: np.ndarray | None, draw: EventDraw, eligible: BoolArray | None) -> Decision:
        """The policy's decision, its distribution reused when it depends on nothing."""
        if eligible is not None or self.policy.observes != "nothing":
            return self.policy.select(x, draw, eligible)
        if self.free_probabilities is None:
            self.free_probabilities = self.policy.probabilities()
        p = self.free_probabilities
        arm = sample_index(p, draw)
        return Decision(arm=arm, propensity=float(p[arm]), probabilities=p)


class DecisionEngine:
    def __init__(self, store: RedisStore, settings: Settings) -> None:
        self.store = store
        self.settings = settings
        self.cache: dict[str, CachedPolicy] = {}
        self.refreshing: dict[str, asyncio.Future[CachedPolicy]] = {}

    async def cached_policy(self, name: str) -> CachedPolicy:
        """The policy ``name`` as this process decides with it, refreshed when it is stale.

        One refresh per policy at a time: the requests that find the cache stale while a
        refresh is on its way await that one. (Each reading the model itself made every request
        in flight re-read it after each reward: under load most of the API's CPU went there.)
        """
        cached = self.cache.get(name)
        if cached is not None and (
            time.monotonic() - cached.checked_at < self.settings.model_refresh_seconds
        ):
            return cached
        refresh = self.refreshing.get(name)
        if refresh is None:
            refresh = asyncio.ensure_future(self.read_policy(name, cached))
            self.refreshing[name] = refresh
            refresh.add_done_callback(lambda done: self.refreshed(name, done))
        # Shielded: a request that goes away does not cancel the refresh the others await.
        return await asyncio.shield(refresh)

    async def current_config(self, name: str) -> CachedPolicy:
        """The cached policy for what a reward needs of it: its config and its reward range,
        not its model. A reward changes the model version, so under rewards alone
        :meth:`cached_policy` would read the whole model again every
        ``model_refresh_seconds`` (LinUCB's A, inverted) for nothing; this checks that the
        config is the cached one (its epoch and revision: one small read) and leaves the model
        to the next decision."""
        cached = self.cache.get(name)
        if cached is None or name in self.refreshing:
            return await self.cached_policy(name)
        now = time.monotonic()
        last = max(cached.checked_at, cached.config_checked_at)
        if now - last < self.settings.model_refresh_seconds:
            return cached
        current = await self.store.model_version(name)
        if current is not None and current[1:] == (cached.epoch, cached.revision):
            cached.config_checked_at = now
            return cached
        return await self.cached_policy(name)  # deleted, reset or new settings

    def refreshed(self, name: str, done: asyncio.Future[CachedPolicy]) -> None:
        """Cache what a refresh read, unless the policy was forgotten meanwhile."""
        if self.refreshing.get(name) is not done:
            return
        del self.refreshing[name]
        error = None if done.cancelled() else done.exception()
        if isinstance(error, PolicyNotFoundError):
            self.cache.pop(name, None)
        elif not done.cancelled() and error is None:
            self.cache[name] = done.result()

    async def read_policy(self, name: str, cached: CachedPolicy | None) -> CachedPolicy:
        """``cached`` if Redis still has its model version, else the policy read again."""
        now = time.monotonic()
        if cached is not None:
            current = await self.store.model_version(name)
            if current == (cached.version, cached.epoch, cached.revision):
                cached.checked_at = now
                return cached
            if current is None or current[1:] != (cached.epoch, cached.revision):
                cached = None  # deleted, reset, re-created or new settings: read them again
        config = cached.config if cached is not None else await self.store.get_config(name)
        model = None if config is None else await self.store.load_model(config)
        if config is None or model is None:
            raise PolicyNotFoundError(name)
        policy = config.policy_from_arrays(model.arrays)
        return CachedPolicy(config, policy, model.version, model.epoch, model.revision, now)

    def forget(self, name: str) -> None:
        """Drop the cached policy (and a refresh on its way): the next request reads it."""
        self.cache.pop(name, None)
        self.refreshing.pop(name, None)

    async def decide(self, name: str, request: DecideRequest) -> DecideResponse:
        cached = await self.cached_policy(name)
        config = cached.config
        if config.observes == "state":
            return await self.decide_step(cached, request)
        if request.session_id is not None or request.state is not None:
            field = "session_id" if request.session_id is not None else "state"
            raise bad_input(f"{field} is for sessions of a qlearning policy", field)
        x = context_vector(request.context, config)
        eligible = eligible_mask(config, request.excluded_arms)
        event_id = request.event_id or uuid.uuid4().hex
        decision = cached.select(x, EventDraw(event_id), eligible)
        record = decision_record(cached, event_id, decision, request, context=request.context)
        learned_x = None
        if config.observes == "context" and x is not None:
            learned_x = x[decision.arm] if x.ndim == 2 else x
        return decide_response(await self.record(config, decision.arm, learned_x, record))

    async def record(
        self,
        config: PolicyConfig,
        arm: int,
        learned_x: np.ndarray | None,
        record: dict[str, Any],
        deferred: bool = False,
    ) -> dict[str, Any]:
        """Store a bandit decision (its event id is ``record["event_id"]``): the record as it
        now stands, this one or the one stored before under the same event id."""
        event_id = record["event_id"]
        try:
            stored = await self.store.record_decision(
                config, event_id, arm, learned_x, record, deferred=deferred
            )
        except RedisError as error:
            if not redis_unavailable(error):
                raise
            raise storage_unavailable(event_id) from None
        except EntryTooLargeError as error:
            raise ProblemError(413, "Context too large", str(error), "context") from None
        if stored is not None:  # this event id was decided before: the same answer
            return stored
        metrics.DECISIONS.labels(policy=config.name, arm=config.arms[arm]).inc()
        return record

    async def decide_step(self, cached: CachedPolicy, request: DecideRequest) -> DecideResponse:
        """One step of a session: the epsilon-greedy action for its state (notes §9.2.1)."""
        config = cached.config
        if request.session_id is None:
            raise bad_input(
                "a qlearning decision needs the session_id of its session", "session_id"
            )
        if request.state is None:
            raise bad_input("a qlearning decision needs the session's current state", "state")
        if request.context is not None:
            raise bad_input("qlearning decides on the state; send no context", "context")
        if request.state >= (config.n_states or 0):
            raise bad_input(f"state must be in [0, {config.n_states})", "state")
        eligible = eligible_mask(config, request.excluded_arms)
        event_id = request.event_id or uuid.uuid4().hex
        decision = cached.policy.select(request.state, EventDraw(event_id), eligible)
        arm = config.arms[decision.arm]
        record = decision_record(
            cached, event_id, decision, request, session_id=request.session_id, state=request.state
        )
        try:
            stored = await self.store.record_step(
                config, event_id, request.session_id, decision.arm, request.state, record
            )
        except RedisError as error:
            if not redis_unavailable(error):
                raise
            raise storage_unavailable(event_id) from None
        if stored.outcome not in ("ok", "exists"):
            raise session_conflict(request.session_id, stored.outcome, stored.data["detail"])
        if stored.outcome == "ok":
            metrics.DECISIONS.labels(policy=config.name, arm=arm).inc()
        return decide_response(stored.data)

    async def reward(
        self,
        name: str,
        event_id: str,
        reward: float,
        next_state: int | None = None,
        done: bool = False,
    ) -> RewardStatus | Literal["unknown"]:
        """The outcome of a reward: ``unknown`` for an event never decided or expired (nothing
        changes; the v1 route answers 404 for it, the Personalizer routes 204)."""
        cached = await self.current_config(name)
        config, policy = cached.config, cached.policy
        if config.observes == "state":
            return await self.reward_step(config, event_id, reward, next_state, done)
        if next_state is not None or done:
            field = "next_state" if next_state is not None else "done"
            raise bad_input(f"{field} is for sessions of a qlearning policy", field)
        if abs(reward) > config.reward_bound:
            bound = config.reward_bound
            raise bad_input(f"this policy learns rewards in [{-bound:g}, {bound:g}]", "reward")
        low, high = policy.reward_range()
        if not low <= reward <= high:
            raise bad_input(f"this policy learns rewards in [{low:g}, {high:g}]", "reward")
        status, arm = await self.store.record_reward(config.name, event_id, reward)
        arm_name = "" if arm is None else config.arms[arm]
        metrics.REWARDS.labels(policy=name, arm=arm_name, status=status).inc()
        return status

    async def reward_step(
        self,
        config: PolicyConfig,
        event_id: str,
        reward: float,
        next_state: int | None,
        done: bool,
    ) -> RewardStatus | Literal["unknown"]:
        """A session step's reward and where it led: the next state, or the end (``done``)."""
        if (next_state is None) == (not done):
            raise bad_input(
                "a session step's reward needs either next_state (the session goes on) or "
                "done: true (it ended), not both",
                "next_state",
            )
        if next_state is not None and next_state >= (config.n_states or 0):
            raise bad_input(f"next_state must be in [0, {config.n_states})", "next_state")
        status, arm, reported = await self.store.record_step_reward(
            config.name, event_id, reward, next_state
        )
        if status == "conflict":
            before_reward, before_next = reported.split(" ")
            before = "done" if before_next == "-1" else f"next_state {before_next}"
            raise ProblemError(
                409,
                "Step already rewarded",
                f"step {event_id!r} was rewarded {before_reward} with {before}; a step takes "
                "one reward and one transition (nothing was changed)",
                "event_id",
            )
        arm_name = "" if arm is None else config.arms[arm]
        metrics.REWARDS.labels(policy=config.name, arm=arm_name, status=status).inc()
        return status


def decision_record(
    cached: CachedPolicy,
    event_id: str,
    decision: Decision,
    request: DecideRequest,
    **inputs: Any,
) -> dict[str, Any]:
    """What the log keeps of a decision: its arm and propensities, and what it was made on
    (``inputs``: the context, or a session step's session id and state)."""
    arms = cached.config.arms
    return {
        "event_id": event_id,
        "timestamp": time.time(),
        "arm": arms[decision.arm],
        "propensity": decision.propensity,
        "probabilities": dict(zip(arms, decision.probabilities.tolist(), strict=True)),
        "model_version": cached.version,
        **inputs,
        "excluded_arms": request.excluded_arms,
    }


def decide_response(record: dict[str, Any]) -> DecideResponse:
    """The answer to a decide call from the decision's record (a session step's has its
    session id and step too)."""
    return DecideResponse(
        event_id=record["event_id"],
        arm=record["arm"],
        propensity=record["propensity"],
        probabilities=record["probabilities"],
        model_version=record["model_version"],
        session_id=record.get("session_id"),
        step=record.get("step"),
    )


def event_not_found(name: str, event_id: str) -> ProblemError:
    return ProblemError(
        404,
        "Event not found",
        f"no decision {event_id!r} of policy {name!r} is awaiting a reward: it was never made, "
        "or it expired (nothing was changed)",
        "event_id",
    )


def session_conflict(session_id: str, outcome: str, detail: str) -> ProblemError:
    """The 409 for a step the session cannot take (see ``lua/step_decide.lua``)."""
    reasons = {
        "ended": f"session {session_id!r} has ended ({detail}); start a new session id",
        "awaiting": f"session {session_id!r} awaits the reward of step {detail!r}; report it "
        "(with next_state or done) before the next decision",
        "mismatch": f"session {session_id!r} moved to state {detail} with its last reward; "
        "decide from that state",
    }
    field = "state" if outcome == "mismatch" else "session_id"
    return ProblemError(409, "Session not ready for this step", reasons[outcome], field)


def eligible_mask(config: PolicyConfig, excluded: list[str]) -> np.ndarray | None:
    """The eligible arms as a mask, or a 422 naming ``excluded_arms``."""
    if not excluded:
        return None
    index = {arm: k for k, arm in enumerate(config.arms)}
    unknown = [arm for arm in excluded if arm not in index]
    if unknown:
        raise bad_input(
            f"unknown arms {unknown}; this policy has {list(config.arms)}", "excluded_arms"
        )
    mask = np.ones(config.n_arms, dtype=bool)
    mask[[index[arm] for arm in excluded]] = False
    if not mask.any():
        raise bad_input("every arm is excluded; at least one must stay eligible", "excluded_arms")
    return mask
