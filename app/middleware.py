"""ASGI middleware: a limit on request bodies, and request latency per route for /metrics."""

from __future__ import annotations

import time
from typing import Any

from starlette.requests import Request
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app import metrics
from app.errors import ProblemError


class BodySizeLimit:
    """Answer 413 to bodies over ``max_bytes`` before the application reads them."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app, self.max_bytes = app, max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = dict(scope["headers"])
        length = headers.get(b"content-length")
        if length is not None and int(length) > self.max_bytes:
            await self.reject(scope, receive, send)
            return
        if length is not None or b"chunked" not in headers.get(b"transfer-encoding", b""):
            await self.app(scope, receive, send)
            return
        # No length given (chunked): read ahead, at most max_bytes, then replay the body.
        chunks, size, more = [], 0, True
        while more:
            message = await receive()
            chunks.append(message.get("body", b""))
            size += len(chunks[-1])
            more = message.get("more_body", False)
            if size > self.max_bytes:
                await self.reject(scope, receive, send)
                return
        body: bytes | None = b"".join(chunks)

        async def replay() -> Message:
            nonlocal body
            if body is None:  # after the body, what the server says next (a disconnect)
                return await receive()
            message: Message = {"type": "http.request", "body": body, "more_body": False}
            body = None
            return message

        await self.app(scope, replay, send)

    async def reject(self, scope: Scope, receive: Receive, send: Send) -> None:
        detail = f"the request body exceeds the limit of {self.max_bytes} bytes"
        problem = ProblemError(413, "Request body too large", detail, "body")
        await problem.answer(Request(scope))(scope, receive, send)


class RequestMetrics:
    """Observe each request's latency under its route template (``/v1/policies/{name}/...``)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start = time.perf_counter()
        status: dict[str, Any] = {"code": 500}

        async def send_and_note(message: Message) -> None:
            if message["type"] == "http.response.start":
                status["code"] = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, send_and_note)
        finally:
            route = scope.get("route")
            template = getattr(route, "path", "unmatched")
            method = scope["method"]
            metrics.REQUEST_SECONDS.labels(method=method, route=template).observe(
                time.perf_counter() - start
            )
            metrics.REQUESTS.labels(method=method, route=template, status=status["code"]).inc()
