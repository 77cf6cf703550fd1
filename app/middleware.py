"""The service's one ASGI middleware: what every request passes before any route reads its body.

In order, a request is refused (a problem document, nothing read or written) when:

1. its ``Host`` is not one this service answers to (without API keys: loopback names only, so a
   DNS-rebinding page cannot read the service from a browser);
2. it changes state (POST, PUT, PATCH, DELETE) from another site: a browser's ``Origin`` or
   ``Sec-Fetch-Site`` says so (a cross-site form post carries no key but would act on a
   keyless loopback service);
3. keys are configured, the route needs one, and the request has no valid key (401 before the
   body is read: an anonymous client cannot make a worker buffer its body);
4. its body is larger than ``SDM_MAX_BODY_BYTES`` (413), by its ``Content-Length`` or, for a
   chunked body, as it is read.

The scope of a valid key is left in the ASGI scope (``sdm.scope``) for the routes' admin check
(:mod:`app.auth`), and every request's latency is observed under its route template for
``/metrics``.
"""

from __future__ import annotations

import time
from urllib.parse import urlsplit

from starlette.requests import Request
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app import metrics
from app.errors import ProblemError
from app.settings import Settings

#: The scope key under which the request's API key scope is left for the routes.
KEY_SCOPE = "sdm.scope"
#: The scope key under which a route served outside the router leaves its template (metrics).
ROUTE_TEMPLATE = "sdm.route"
#: Routes that never need a key: liveness and readiness probes.
PROBES = frozenset({"/healthz", "/readyz"})
DOCS = frozenset({"/docs", "/docs/oauth2-redirect", "/redoc", "/openapi.json"})
#: The dashboard's page and assets (no data in them: every data call they make needs a key).
DASHBOARD = frozenset({"/", "/ui", "/ui/"})
DASHBOARD_PREFIX = "/ui/static/"
LOOPBACK_HOSTS = frozenset({"localhost", "127.0.0.1", "::1"})
UNSAFE_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})


def host_name(value: str) -> str:
    """The host of a ``Host`` header or an origin, without port or brackets, lowercase."""
    try:
        return (urlsplit(f"//{value}").hostname or "").lower()
    except ValueError:  # a malformed port or bracket
        return ""


class Gate:
    """See the module docstring."""

    def __init__(self, app: ASGIApp, settings: Settings) -> None:
        self.app, self.settings = app, settings
        self.max_bytes = settings.max_body_bytes
        extra = {host_name(name.strip()) for name in settings.allowed_hosts.split(",")}
        extra.discard("")
        if settings.keys:
            self.hosts: frozenset[str] | None = frozenset(extra) if extra else None
        else:
            self.hosts = LOOPBACK_HOSTS | {host_name(settings.bind_host)} | extra
        self.public = set(PROBES) | DASHBOARD
        if settings.docs_are_public:
            self.public |= DOCS
        if settings.metrics_are_public:
            self.public.add("/metrics")

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        start = time.perf_counter()
        status = 500

        async def send_and_note(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        try:
            problem = self.refusal(scope)
            if problem is not None:
                await problem.answer(Request(scope))(scope, receive, send_and_note)
                return
            await self.pass_on(scope, receive, send_and_note)
        finally:
            template = scope.get(ROUTE_TEMPLATE) or getattr(scope.get("route"), "path", "unmatched")
            method = scope["method"]
            metrics.REQUEST_SECONDS.labels(method=method, route=template).observe(
                time.perf_counter() - start
            )
            metrics.REQUESTS.labels(method=method, route=template, status=status).inc()

    def refusal(self, scope: Scope) -> ProblemError | None:
        """Why the request is refused before anything reads it, or ``None``."""
        headers: dict[bytes, bytes] = {}
        for name, value in scope["headers"]:
            headers.setdefault(name, value)  # the first of repeated headers
        if self.hosts is not None:
            host = host_name(headers.get(b"host", b"").decode("latin-1"))
            if host not in self.hosts:
                return ProblemError(
                    421,
                    "Host not served",
                    f"this service does not answer to the host {host!r}; add it to "
                    "SDM_ALLOWED_HOSTS to serve it",
                    "Host",
                )
        if scope["method"] in UNSAFE_METHODS and self.cross_site(headers):
            return ProblemError(
                403,
                "Cross-site request",
                "a browser sent this request from another site; state changes are only "
                "accepted from this service's own origin or from non-browser clients",
                "Origin",
            )
        path = scope["path"]
        if self.settings.keys and path not in self.public and not path.startswith(DASHBOARD_PREFIX):
            key = headers.get(b"x-api-key") or headers.get(b"ocp-apim-subscription-key")
            found = self.settings.scope_of(None if key is None else key.decode("latin-1"))
            if found is None:
                return ProblemError(
                    401,
                    "Unauthorized",
                    "missing or unknown API key (send it as X-API-Key or "
                    "Ocp-Apim-Subscription-Key)",
                    headers={"WWW-Authenticate": "ApiKey"},
                )
            scope[KEY_SCOPE] = found
        length = headers.get(b"content-length")
        if length is not None:
            if not length.isdigit():
                return ProblemError(400, "Bad Content-Length", "Content-Length is not a number")
            if int(length) > self.max_bytes:
                return self.too_large()
        return None

    def cross_site(self, headers: dict[bytes, bytes]) -> bool:
        """Whether a browser says the request comes from another site (or an opaque origin:
        a sandboxed frame, a file)."""
        if headers.get(b"sec-fetch-site", b"").lower() in (b"cross-site", b"same-site"):
            return True
        origin = headers.get(b"origin")
        if origin is None:
            return False
        if origin == b"null":
            return True
        host = headers.get(b"host", b"").decode("latin-1").lower()
        return urlsplit(origin.decode("latin-1")).netloc.lower() != host

    def too_large(self) -> ProblemError:
        detail = f"the request body exceeds the limit of {self.max_bytes} bytes"
        return ProblemError(413, "Request body too large", detail, "body")

    async def pass_on(self, scope: Scope, receive: Receive, send: Send) -> None:
        """The request to the app; a body without a length (chunked, whatever the case of the
        header's value) is read ahead, at most ``max_bytes``, then replayed."""
        headers = dict(scope["headers"])
        if (
            b"content-length" in headers
            or b"chunked" not in headers.get(b"transfer-encoding", b"").lower()
        ):
            await self.app(scope, receive, send)
            return
        chunks, size, more = [], 0, True
        while more:
            message = await receive()
            if message["type"] != "http.request":  # the client went away
                return
            chunks.append(message.get("body", b""))
            size += len(chunks[-1])
            more = message.get("more_body", False)
            if size > self.max_bytes:
                await self.too_large().answer(Request(scope))(scope, receive, send)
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
