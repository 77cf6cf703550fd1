"""The service's ASGI application: ``create_app()`` builds it (``uvicorn --factory
app.main:create_app``).

Settings come from ``SDM_*`` environment variables (``app/settings.py``). Without
``SDM_REDIS_URL`` the app starts an embedded Redis in ``SDM_DATA_DIR``; ``sdm serve`` starts that
server once for all its worker processes and hands them its URL.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import multiprocessing
import os
from collections.abc import AsyncIterator

from fastapi import FastAPI
from starlette.types import ASGIApp
from threadpoolctl import threadpool_limits

import sdm_core
from app import dashboard, errors
from app.api import decisions, evaluate, events, health, policies, rewards, series
from app.engine import DecisionEngine
from app.hotpath import HotPath
from app.lifecycle import PARENT_PID, DataDirLock, die_with_parent_process
from app.middleware import Gate
from app.personalizer import routes as personalizer
from app.personalizer.loop import PersonalizerLoop
from app.settings import Settings
from app.store.embedded import EmbeddedRedis
from app.store.redis_store import RedisStore
from app.sweeper import Sweeper
from app.timeseries import Sampler, SeriesSettings
from sdm_core.features import hasher

DESCRIPTION = """
Decisions for applications: ask **decide** which arm (landing page, layout, offer) to show for a
context, report its **reward** later. Bandit policies from `sdm_core` (ETC, UCB, LinUCB,
epsilon-greedy, Thompson sampling) learn from the rewards; every decision is logged with its
propensity for offline evaluation. State lives in Redis, shared by all API processes.

Errors are `application/problem+json` documents naming the offending `field`.

The **Personalizer** routes (`/personalizer/v1.0/...` and `/personalizer/...?api-version=
2022-09-01-preview`) follow Microsoft's Personalizer REST reference, error bodies included, so
existing Personalizer clients can point here.
"""


def create_app(settings: Settings | None = None) -> ASGIApp:
    """The service: the gate (:mod:`app.middleware`), the hot routes (:mod:`app.hotpath`), then
    the FastAPI application with every route."""
    if PARENT_PID in os.environ and multiprocessing.parent_process() is not None:
        die_with_parent_process(int(os.environ[PARENT_PID]))  # a worker of sdm serve
    settings = settings or Settings()
    settings.keys  # noqa: B018 - a malformed SDM_API_KEYS fails at start, not at first request

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        # Requests are served one at a time per process, on small matrices: BLAS threads only
        # spin (with 2 threads a Personalizer reward cost 3.9 ms of API CPU instead of 0.8).
        threadpool_limits(limits=1, user_api="blas")
        # Load the feature hasher (River, seconds of imports) now rather than in the first
        # request with a dict context.
        await asyncio.to_thread(hasher, settings.personalizer_context_dim)
        # Served by uvicorn itself with no Redis URL: this process owns the data directory.
        lock = DataDirLock(settings.data_dir) if settings.redis_url is None else None
        embedded = EmbeddedRedis(settings.data_dir) if lock is not None else None
        url = embedded.url if embedded is not None else settings.redis_url
        assert url is not None
        store = RedisStore.from_url(
            url,
            timeout=settings.redis_timeout_seconds,
            log_cap=settings.event_log_max_entries,
            retention_seconds=settings.event_retention_seconds,
            cluster=settings.redis_cluster,
            max_connections=settings.redis_max_connections,
            max_entry_bytes=settings.max_log_entry_bytes,
        )
        await store.migrate_models()
        engine = DecisionEngine(store, settings)
        app.state.store, app.state.engine = store, engine
        app.state.personalizer = PersonalizerLoop(engine, settings)
        # Move everything built at start-up out of the collector's reach: full collections of
        # this long-lived heap otherwise pause the event loop for ~100 ms (the p99 tail).
        gc.collect()
        gc.freeze()
        stop = asyncio.Event()
        sweeper = asyncio.create_task(Sweeper(store, settings).run(stop))
        sampler = asyncio.create_task(Sampler(store, SeriesSettings()).run(stop))
        try:
            yield
        finally:
            stop.set()
            await sweeper
            await sampler
            await store.close()
            if embedded is not None:
                embedded.shutdown()
            if lock is not None:
                lock.release()

    app = FastAPI(
        title="sdm decision service",
        version=sdm_core.__version__,
        description=DESCRIPTION,
        lifespan=lifespan,
        docs_url=None,  # served from bundled assets by app.dashboard
        redoc_url=None,
    )
    app.state.settings = settings
    errors.install(app)
    routers = (policies, decisions, rewards, events, evaluate, series, health)
    for router in (*(module.router for module in routers), *personalizer.routers):
        app.include_router(router)
    dashboard.install(app)
    return Gate(HotPath(app), settings)
