"""Errors as ``application/problem+json`` (RFC 9457): title, status, detail, the field at fault."""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import ValidationError
from redis.exceptions import (
    BusyLoadingError,
    ConnectionError,
    MasterDownError,
    OutOfMemoryError,
    ReadOnlyError,
    RedisError,
    ResponseError,
    TimeoutError,
    TryAgainError,
)
from starlette.exceptions import HTTPException as StarletteHTTPException

from app.personalizer.errors import error_response, is_personalizer
from app.store.redis_store import PolicyNotFoundError

PROBLEM = "application/problem+json"
RETRY_AFTER_SECONDS = "1"
log = logging.getLogger("sdm.errors")
#: Redis errors that mean "not now" (a long script, out of memory, a failing snapshot, a
#: replica, a cluster moving slots), by their error code, which a script's error carries too.
UNAVAILABLE_CODES = ("BUSY", "OOM", "MISCONF", "READONLY", "MASTERDOWN", "TRYAGAIN", "NOREPLICAS")


class ProblemError(Exception):
    """An error the client can act on, answered as a problem document."""

    def __init__(
        self,
        status: int,
        title: str,
        detail: str,
        field: str | None = None,
        headers: dict[str, str] | None = None,
        extra: dict[str, Any] | None = None,
    ) -> None:
        super().__init__(detail)
        self.status, self.title, self.detail, self.field = status, title, detail, field
        self.headers, self.extra = headers, extra or {}

    def answer(self, request: Request) -> JSONResponse:
        """This error as the route's clients expect it: a problem document, or on the
        Personalizer routes Personalizer's error body."""
        path = request.url.path
        if is_personalizer(path):
            code = self.extra.get("code")
            return error_response(
                self.status, self.detail, path, code, self.field, headers=self.headers
            )
        return self.response()

    def response(self) -> JSONResponse:
        """The problem document of this error."""
        body: dict[str, Any] = {
            "type": "about:blank",
            "title": self.title,
            "status": self.status,
            "detail": self.detail,
        }
        if self.field is not None:
            body["field"] = self.field
        body.update(self.extra)
        return JSONResponse(body, status_code=self.status, media_type=PROBLEM, headers=self.headers)


def storage_unavailable(event_id: str | None = None) -> ProblemError:
    """503 for Redis down or too slow. Every write is one atomic script, so nothing is ever half
    written, but a request whose answer timed out may have been applied: a retry with the same
    event id is safe (a repeated decision returns the first, a second reward is not learned)."""
    detail = (
        "Redis did not answer; the request was applied entirely or not at all. Retry shortly: "
        "retrying with the same event_id is safe."
    )
    return ProblemError(
        503,
        "Storage unavailable",
        detail,
        headers={"Retry-After": RETRY_AFTER_SECONDS},
        extra={} if event_id is None else {"event_id": event_id},
    )


def redis_unavailable(error: RedisError) -> bool:
    """Whether a Redis error means the service should answer 503 and be retried: Redis down or
    slow, or an error reply meaning "not now"."""
    if isinstance(error, ConnectionError | TimeoutError | BusyLoadingError):
        return True
    if isinstance(error, OutOfMemoryError | ReadOnlyError | TryAgainError | MasterDownError):
        return True
    message = str(error)
    return isinstance(error, ResponseError) and any(
        message.startswith(f"{code} ") or f"-{code} " in message for code in UNAVAILABLE_CODES
    )


def bad_input(detail: str, field: str) -> ProblemError:
    return ProblemError(422, "Invalid request", detail, field)


def policy_not_found(name: str) -> ProblemError:
    return ProblemError(404, "Policy not found", f"no policy named {name!r}", "name")


def field_of(location: tuple[Any, ...] | list[Any]) -> str:
    """``("body", "context", 3)`` as ``"context[3]"``: the offending field as a client writes it."""
    parts = [
        part
        for part in location
        if part not in ("body", "query", "path") and not (isinstance(part, str) and "[" in part)
    ]  # pydantic names the union member it tried ("list[float]"): not a field of the client's
    text = ""
    for part in parts:
        text += f"[{part}]" if isinstance(part, int) else (f".{part}" if text else str(part))
    return text or "body"


def validation_problem(errors: Sequence[Any]) -> ProblemError:
    """The 422 of a request that does not validate, naming its first offending field."""
    first = errors[0] if errors else {}
    field = field_of(first.get("loc", ()))
    return bad_input(f"{field}: {first.get('msg', 'invalid')}", field)


def problem_for(error: Exception) -> ProblemError:
    """The problem document answering ``error`` (an unexpected one is logged: a 500)."""
    if isinstance(error, ProblemError):
        return error
    if isinstance(error, PolicyNotFoundError):
        return policy_not_found(error.args[0])
    if isinstance(error, RequestValidationError | ValidationError):
        return validation_problem(error.errors())
    if isinstance(error, StarletteHTTPException):
        return ProblemError(error.status_code, str(error.detail), str(error.detail))
    if isinstance(error, OSError) or (isinstance(error, RedisError) and redis_unavailable(error)):
        return storage_unavailable()
    log.error("internal error", exc_info=error)
    return ProblemError(
        500, "Internal error", "the service failed on this request; its log says why"
    )


def install(app: FastAPI) -> None:
    """Answer every error of the service as a problem document (Personalizer's error body on
    its routes)."""

    async def on_error(request: Request, error: Exception) -> JSONResponse:
        return problem_for(error).answer(request)

    handled: tuple[type[Exception], ...] = (
        ProblemError,
        RequestValidationError,
        StarletteHTTPException,
        PolicyNotFoundError,
        RedisError,
        OSError,
        Exception,
    )
    for kind in handled:
        app.add_exception_handler(kind, on_error)
