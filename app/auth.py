"""API keys: an admin scope (manage policies, read logs) and a client scope (decide, reward).

Keys come from ``SDM_API_KEYS`` and are sent as ``X-API-Key``, or as
``Ocp-Apim-Subscription-Key`` as Personalizer clients send theirs; an admin key may do anything
a client key may. With no key configured every request is allowed, and ``sdm serve`` then binds
to loopback only.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from typing import Annotated

from fastapi import Depends, Request, Security
from fastapi.security import APIKeyHeader

from app.errors import ProblemError
from app.middleware import KEY_SCOPE
from app.settings import Scope, Settings

#: The key as the OpenAPI document shows it (Swagger UI's "Authorize" sends it); the value was
#: checked by the middleware.
API_KEY = APIKeyHeader(name="X-API-Key", auto_error=False)


def require(scope: Scope) -> Callable[..., Awaitable[None]]:
    """A dependency that lets through requests whose key has ``scope`` (or admin). The key was
    checked by :class:`app.middleware.Gate` before the body was read; its scope is here."""

    async def check(request: Request, _: Annotated[str | None, Security(API_KEY)] = None) -> None:
        settings: Settings = request.app.state.settings
        if not settings.keys:
            return
        found = request.scope.get(KEY_SCOPE)
        if found is None:
            raise ProblemError(
                401,
                "Unauthorized",
                "missing or unknown API key (send it as X-API-Key or Ocp-Apim-Subscription-Key)",
                headers={"WWW-Authenticate": "ApiKey"},
            )
        if scope == "admin" and found != "admin":
            raise ProblemError(403, "Forbidden", "this route needs an admin API key")

    return check


AdminKey = Depends(require("admin"))
ClientKey = Depends(require("client"))
