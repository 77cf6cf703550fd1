"""Operations: liveness, readiness (Redis reachable and taking writes) and Prometheus metrics.

The probes need no key; ``/metrics`` needs one when keys are configured (``SDM_PUBLIC_METRICS``).
"""

from __future__ import annotations

from fastapi import APIRouter, Response

from app import metrics
from app.api.deps import StoreDep
from app.errors import RETRY_AFTER_SECONDS, ProblemError

router = APIRouter(tags=["operations"])


@router.get("/healthz", summary="The process is alive")
async def healthz() -> dict[str, str]:
    return {"status": "ok"}


@router.get("/readyz", summary="Redis answers and takes writes: the service can decide and learn")
async def readyz(store: StoreDep) -> dict[str, str]:
    try:
        await store.ping()
        full = await store.out_of_memory()
    except Exception:
        raise not_ready("Redis does not answer") from None
    if full:
        raise not_ready("Redis is out of memory (maxmemory reached): it refuses writes")
    return {"status": "ready"}


def not_ready(detail: str) -> ProblemError:
    return ProblemError(
        503, "Storage unavailable", detail, headers={"Retry-After": RETRY_AFTER_SECONDS}
    )


@router.get("/metrics", summary="Prometheus metrics", response_class=Response)
async def prometheus_metrics() -> Response:
    body, content_type = metrics.exposition()
    return Response(body, media_type=content_type)
