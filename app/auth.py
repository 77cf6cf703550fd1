"""API keys: an admin scope (manage policies, read logs) and a client scope (decide, reward).

Keys come from ``SDM_API_KEYS`` and are sent as ``X-API-Key``, or as
``Ocp-Apim-Subscription-Key`` as Personalizer clients send theirs; an admin key may do anything
a client key may. With no key configured every request is allowed, and ``sdm serve`` then binds
to loopback only.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from typing import Annotated

from fastapi import Depends, Header, Request

from app.errors import ProblemError
from app.settings import Scope, Settings


def require(scope: Scope) -> Callable[..., Awaitable[None]]:
    """A dependency that lets through requests whose key has ``scope`` (or admin)."""

    async def check(
        request: Request,
        x_api_key: Annotated[str | None, Header()] = None,
        ocp_apim_subscription_key: Annotated[str | None, Header()] = None,
    ) -> None:
        settings: Settings = request.app.state.settings
        if not settings.keys:
            return
        found = settings.scope_of(x_api_key or ocp_apim_subscription_key)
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
