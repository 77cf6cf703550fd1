"""The event log: every decision joined with what it earned, as JSON lines for offline work.

Each line is one decision, oldest first::

    {"event_id": "...", "timestamp": 1765000000.1, "arm": "a", "propensity": 0.97,
     "probabilities": {"a": 0.97, "b": 0.03}, "model_version": 12, "context": {...},
     "excluded_arms": [], "reward": 1.0, "reward_status": "accepted",
     "late_rewards": 0, "duplicate_rewards": 0}

``reward_status`` is ``accepted`` (the client's reward was learned), ``defaulted`` (none came
within the reward wait; ``reward`` is the default that was learned), ``pending`` (still within the
wait, or a deferred decision never activated; ``reward`` is null) or ``reset`` (the policy was
reset before any reward came). Rewards not learned are counted: ``late_rewards``,
``duplicate_rewards``, ``inactive_rewards`` (sent before a deferred decision was activated), and
with reward aggregation ``sum`` ``received_rewards`` (added up; the sum is the ``accepted``
reward learned at the end of the wait).

A Personalizer decision (``app/personalizer``) has as ``context`` the request itself:
``{"contextFeatures": [...], "actions": [{"id", "features"}, ...]}`` (and a multi-slot one's
``slot``), and its ``arm`` and ``probabilities`` name the actions by id.

A qlearning step has ``session_id``, ``state`` and ``step`` (from 0 within its session) in place
of ``context``, and with its learned reward where the step led: ``next_state``, or
``"done": true`` (the session ended, or was abandoned and closed with the default reward).
"""

from __future__ import annotations

import json
from collections.abc import AsyncIterator
from typing import Any

from fastapi import APIRouter, Query
from fastapi.responses import StreamingResponse

from app.api.deps import StoreDep
from app.api.problems import problems
from app.auth import AdminKey
from app.errors import policy_not_found
from app.schemas import PolicyName
from app.store.redis_store import RedisStore

router = APIRouter(prefix="/v1/policies", tags=["events"])


#: How long past its reward wait a decision's outcome may come (the sweeper's pace, a slow
#: Redis): the log is read that far ahead for a decision whose event has expired, before asking
#: whether it is still pending.
OUTCOME_GRACE_SECONDS = 60.0
#: Decisions whose events are read in one round trip.
JOIN_BATCH = 200
#: What the join reads of an event (see ``lua/decide.lua``, ``lua/reward.lua``).
EVENT_FIELDS = (
    "entry",
    "state",
    "epoch",
    "reward",
    "reported",
    "late_rewards",
    "duplicate_rewards",
    "inactive_rewards",
    "received_rewards",
)
COUNTED = ("late_rewards", "duplicate_rewards")  # always in a line
COUNTED_IF_ANY = ("inactive_rewards", "received_rewards")


async def joined_events(
    store: RedisStore, name: str, limit: int | None, since: float | None = None
) -> AsyncIterator[bytes]:
    """The joined log as JSON lines (see :func:`joined_records`)."""
    async for record in joined_records(store, name, limit, since):
        yield (json.dumps(record) + "\n").encode()


async def joined_records(
    store: RedisStore, name: str, limit: int | None, since: float | None = None
) -> AsyncIterator[dict[str, Any]]:
    """The decisions of the log (from ``since``, a Unix time, on), each joined with its outcome,
    streamed. A decision whose event is still kept (its reward wait plus
    ``SDM_EVENT_RETENTION_SECONDS``) has its outcome and its counts of rewards not learned on
    the event; for an older one a second reader of the log looks ahead for them, up to its reward
    wait plus :data:`OUTCOME_GRACE_SECONDS`."""
    config = await store.get_config(name)
    version = await store.model_version(name)
    if config is None or version is None:
        return
    start = "-" if since is None else f"{max(0, int(since * 1000))}-0"
    ahead = Lookahead(store, name, start, config.reward_wait_seconds + OUTCOME_GRACE_SECONDS)
    emitted = 0
    async for batch in decision_batches(store.log_entries(name, start), limit):
        events = await store.events(name, [data["event_id"] for _, data in batch], EVENT_FIELDS)
        for (entry_id, data), event in zip(batch, events, strict=True):
            outcome = outcome_on_event(event, entry_id, version[1], "session_id" in data)
            if outcome is None:  # the event is gone: its outcome is in the log
                outcome = await ahead.outcome_of(data["event_id"], entry_id)
            yield {**data, **outcome}
            emitted += 1
            if limit is not None and emitted >= limit:
                return


async def decision_batches(
    entries: AsyncIterator[tuple[str, str, dict[str, Any]]], limit: int | None
) -> AsyncIterator[list[tuple[str, dict[str, Any]]]]:
    """The log's decisions as ``(entry id, decision)``, in batches of :data:`JOIN_BATCH` (or of
    what is left of ``limit``)."""
    batch: list[tuple[str, dict[str, Any]]] = []
    taken = 0
    async for entry_id, kind, data in entries:
        if kind != "decision":
            continue
        batch.append((entry_id, data))
        if len(batch) >= min(JOIN_BATCH, (limit or JOIN_BATCH) - taken):
            taken += len(batch)
            yield batch
            batch = []
    if batch:
        yield batch


def outcome_on_event(
    event: dict[str, str], entry_id: str, epoch: str, step: bool
) -> dict[str, Any] | None:
    """The outcome of the decision logged as ``entry_id`` from its event, or ``None`` if the
    event is gone (or belongs to another decision of the same id)."""
    if event.get("entry") != entry_id:
        return None
    outcome: dict[str, Any] = {key: int(event.get(key, 0)) for key in COUNTED}
    outcome.update({key: int(event[key]) for key in COUNTED_IF_ANY if key in event})
    state = event["state"]
    if state in ("rewarded", "defaulted"):
        outcome["reward_status"] = "accepted" if state == "rewarded" else "defaulted"
        if "reported" in event:  # a session step's reward and where it led
            reward, next_state = event["reported"].split(" ")
            outcome["reward"] = json.loads(reward)
            outcome.update(
                {"done": True} if next_state == "-1" else {"next_state": int(next_state)}
            )
        else:
            outcome["reward"] = json.loads(event["reward"])
            if step:  # abandoned: closed with the default reward
                outcome["done"] = True
    else:
        outcome["reward"] = None
        outcome["reward_status"] = "pending" if event["epoch"] == epoch else "reset"
    return outcome


class Lookahead:
    """A second reader of the log, ahead of the decisions being joined: the outcome of each
    event it has passed, and the resets. Only decisions whose events are gone need it."""

    def __init__(self, store: RedisStore, name: str, start: str, reach_seconds: float) -> None:
        self.store, self.name = store, name
        self.entries = store.log_entries(name, start)
        self.reach_ms = int(reach_seconds * 1000)
        #: Outcomes by event id, with the position of their first entry (pruned once the join
        #: is past it: an outcome is logged after its decision).
        self.outcomes: dict[str, tuple[tuple[int, int], dict[str, Any]]] = {}
        self.resets: list[tuple[int, int]] = []
        self.position = (0, 0)  # the stream id of the last entry read
        self.ended = False

    async def outcome_of(self, event_id: str, entry_id: str) -> dict[str, Any]:
        decided_at = stream_position(entry_id)
        for stale in [key for key, (seen, _) in self.outcomes.items() if seen < decided_at]:
            del self.outcomes[stale]
        horizon, asked = decided_at[0] + self.reach_ms, False
        while not self.ended and not self.settled(event_id, decided_at):
            if not asked and self.position[0] > horizon:
                asked = True
                if await self.store.awaits_outcome(self.name, event_id):
                    break  # not in the log yet
            await self.advance()
        outcome = self.outcomes.pop(event_id, ((0, 0), {}))[1]
        outcome = {**dict.fromkeys(COUNTED, 0), **outcome}
        if "reward_status" not in outcome:
            status = "reset" if self.reset_after(decided_at) else "pending"
            outcome.update(reward=None, reward_status=status)
        return outcome

    async def advance(self) -> None:
        """Read one more entry of the log (``ended`` once there is none)."""
        try:
            entry_id, kind, data = await anext(self.entries)
        except StopAsyncIteration:
            self.ended = True
            return
        self.position = stream_position(entry_id)
        if kind == "reset":
            self.resets.append(self.position)
        elif kind == "reward":
            outcome = self.outcomes.setdefault(data["event_id"], (self.position, {}))[1]
            if data["status"] in ("accepted", "defaulted"):
                outcome.update(reward=data["reward"], reward_status=data["status"])
                for transition in ("next_state", "done"):  # a session step's: where it led
                    if transition in data:
                        outcome[transition] = data[transition]
            else:  # not learned (late, duplicate, inactive), or not yet (received, to be summed)
                key = f"{data['status']}_rewards"
                outcome[key] = outcome.get(key, 0) + 1

    def settled(self, event_id: str, decided_at: tuple[int, int]) -> bool:
        """Whether the decision's final outcome is known: learned, or reset away."""
        known = self.outcomes.get(event_id, ((0, 0), {}))[1]
        return "reward_status" in known or self.reset_after(decided_at)

    def reset_after(self, decided_at: tuple[int, int]) -> bool:
        return any(reset > decided_at for reset in self.resets)


def stream_position(entry_id: str) -> tuple[int, int]:
    milliseconds, _, sequence = entry_id.partition("-")
    return int(milliseconds), int(sequence or 0)


@router.get(
    "/{name}/events",
    dependencies=[AdminKey],
    responses={
        200: {"content": {"application/x-ndjson": {}}, "description": "One decision per line."},
        **problems(401, 403, 404, 503),
    },
    response_class=StreamingResponse,
    summary="Export logged decisions joined with their rewards (JSON lines)",
)
async def export_events(
    name: PolicyName,
    store: StoreDep,
    limit: int | None = Query(None, ge=1, description="At most this many decisions."),
    since: float | None = Query(
        None, ge=0, description="Only decisions made at or after this Unix time (seconds)."
    ),
) -> StreamingResponse:
    if await store.get_config(name) is None:
        raise policy_not_found(name)
    return StreamingResponse(
        joined_events(store, name, limit, since), media_type="application/x-ndjson"
    )
