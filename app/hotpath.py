"""The two hot routes, ``POST /v1/policies/{name}/decide`` and ``.../rewards``, served straight
from ASGI: the same engine calls, schemas and errors as the routes of :mod:`app.api`, without the
framework's per-request layers (routing, dependency injection, response-model validation,
exception middleware), which cost more CPU than a decision itself.

Requests are validated from their JSON bytes by pydantic-core (the schemas' own validators, so
bad input gets the same 422 naming its field), answers serialized to JSON bytes the same way.
:class:`app.middleware.Gate` runs before (host, origin, key, body size, metrics), and every
other request goes on to the FastAPI app, where the OpenAPI document still describes these two.
"""

from __future__ import annotations

import re

from fastapi import FastAPI
from pydantic import TypeAdapter
from starlette.types import ASGIApp, Receive, Scope, Send

from app.engine import DecisionEngine, event_not_found
from app.errors import PROBLEM, problem_for
from app.middleware import ROUTE_TEMPLATE
from app.schemas import DecideRequest, DecideResponse, RewardRequest, RewardResponse

#: The hot routes: the policy name as ``PolicyName`` allows it, then the action.
HOT_ROUTE = re.compile(r"^/v1/policies/([A-Za-z0-9][A-Za-z0-9_.\-]{0,63})/(decide|rewards)$")
#: Their templates, as the API's routes name them for /metrics.
TEMPLATES = {
    "decide": "/v1/policies/{name}/decide",
    "rewards": "/v1/policies/{name}/rewards",
}
JSON_HEADERS = [(b"content-type", b"application/json")]
PROBLEM_HEADERS = [(b"content-type", PROBLEM.encode())]

DECIDE_REQUEST = TypeAdapter(DecideRequest)
DECIDE_RESPONSE = TypeAdapter(DecideResponse)
REWARD_REQUEST = TypeAdapter(RewardRequest)
REWARD_RESPONSE = TypeAdapter(RewardResponse)


class HotPath:
    """Serve the hot routes here, pass everything else to ``app``."""

    def __init__(self, app: FastAPI) -> None:
        self.app: ASGIApp = app
        self.state = app.state

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] != "POST":
            await self.app(scope, receive, send)
            return
        match = HOT_ROUTE.match(scope["path"])
        if match is None:
            await self.app(scope, receive, send)
            return
        name, action = match.groups()
        scope[ROUTE_TEMPLATE] = TEMPLATES[action]
        engine: DecisionEngine = self.state.engine
        try:
            body = await read_body(receive)
            if action == "decide":
                payload = await decide(engine, name, body)
            else:
                payload = await reward(engine, name, body)
        except Exception as error:  # every error as the API's routes answer it
            problem = problem_for(error)
            extra = [(k.lower().encode(), v.encode()) for k, v in (problem.headers or {}).items()]
            await respond(
                send, problem.status, bytes(problem.response().body), PROBLEM_HEADERS + extra
            )
            return
        await respond(send, 200, payload, JSON_HEADERS)


async def decide(engine: DecisionEngine, name: str, body: bytes) -> bytes:
    request = DECIDE_REQUEST.validate_json(body)
    return DECIDE_RESPONSE.dump_json(await engine.decide(name, request), exclude_none=True)


async def reward(engine: DecisionEngine, name: str, body: bytes) -> bytes:
    request = REWARD_REQUEST.validate_json(body)
    status = await engine.reward(
        name, request.event_id, request.reward, request.next_state, request.done
    )
    if status == "unknown":
        raise event_not_found(name, request.event_id)
    return REWARD_RESPONSE.dump_json(RewardResponse(event_id=request.event_id, status=status))


async def read_body(receive: Receive) -> bytes:
    """The request body (the gate has bounded its size)."""
    chunks: list[bytes] = []
    while True:
        message = await receive()
        if message["type"] != "http.request":
            break  # the client went away
        chunks.append(message.get("body", b""))
        if not message.get("more_body", False):
            break
    return b"".join(chunks)


async def respond(send: Send, status: int, body: bytes, headers: list[tuple[bytes, bytes]]) -> None:
    length = [(b"content-length", str(len(body)).encode())]
    await send({"type": "http.response.start", "status": status, "headers": headers + length})
    await send({"type": "http.response.body", "body": body})
