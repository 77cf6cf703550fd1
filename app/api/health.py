"""Operations: liveness, readiness (Redis reachable) and Prometheus metrics. No key needed."""

from __future__ import annotations

from fastapi import APIRouter, Response

from app import metrics
from app.api.deps import StoreDep
from app.errors import RETRY_AFTER_SECONDS, ProblemError

router = APIRouter(tags=["operations"])


@router.get("/healthz", summary="The process is alive")
async def healthz() -> dict[str, str]:
    return {"status": "ok"}


@router.get("/readyz", summary="Redis answers: the service can decide and learn")
async def readyz(store: StoreDep) -> dict[str, str]:
    try:
        await store.ping()
    except Exception:
        raise ProblemError(
            503,
            "Storage unavailable",
            "Redis does not answer",
            headers={"Retry-After": RETRY_AFTER_SECONDS},
        ) from None
    return {"status": "ready"}


@router.get("/metrics", summary="Prometheus metrics", response_class=Response)
async def prometheus_metrics() -> Response:
    body, content_type = metrics.exposition()
    return Response(body, media_type=content_type)
