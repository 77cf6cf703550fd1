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


async def joined_events(store: RedisStore, name: str, limit: int | None) -> AsyncIterator[bytes]:
    """The joined log as JSON lines (see :func:`joined_records`)."""
    async for record in joined_records(store, name, limit):
        yield (json.dumps(record) + "\n").encode()


async def joined_records(
    store: RedisStore, name: str, limit: int | None
) -> AsyncIterator[dict[str, Any]]:
    """Two passes over the log: first the outcome of each event, then the decisions with them."""
    outcomes: dict[str, dict[str, Any]] = {}
    resets: list[int] = []
    position = 0
    async for kind, data in store.log_entries(name):
        position += 1
        if kind == "reset":
            resets.append(position)
        elif kind == "reward":
            outcome = outcomes.setdefault(
                data["event_id"], {"late_rewards": 0, "duplicate_rewards": 0}
            )
            if data["status"] in ("accepted", "defaulted"):
                outcome.update(reward=data["reward"], reward_status=data["status"])
                for transition in ("next_state", "done"):  # a session step's: where it led
                    if transition in data:
                        outcome[transition] = data[transition]
            else:  # not learned (late, duplicate, inactive), or not yet (received, to be summed)
                key = f"{data['status']}_rewards"
                outcome[key] = outcome.get(key, 0) + 1
    position = emitted = 0
    async for kind, data in store.log_entries(name):
        position += 1
        if kind != "decision":
            continue
        outcome = outcomes.get(data["event_id"], {"late_rewards": 0, "duplicate_rewards": 0})
        if "reward_status" not in outcome:
            reset_later = any(reset > position for reset in resets)
            outcome = {
                **outcome,
                "reward": None,
                "reward_status": "reset" if reset_later else "pending",
            }
        yield {**data, **outcome}
        emitted += 1
        if limit is not None and emitted >= limit:
            return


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
) -> StreamingResponse:
    if await store.get_config(name) is None:
        raise policy_not_found(name)
    return StreamingResponse(joined_events(store, name, limit), media_type="application/x-ndjson")
