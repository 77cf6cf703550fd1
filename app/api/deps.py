"""What the routes are given: the store and the decision engine of this process.

Async on purpose: FastAPI runs a plain ``def`` dependency in a thread pool, a costly hop on
the hot paths.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from app.engine import DecisionEngine
from app.settings import Settings
from app.store.redis_store import RedisStore


async def get_store(request: Request) -> RedisStore:
    store: RedisStore = request.app.state.store
    return store


async def get_engine(request: Request) -> DecisionEngine:
    engine: DecisionEngine = request.app.state.engine
    return engine


async def get_settings(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


StoreDep = Annotated[RedisStore, Depends(get_store)]
EngineDep = Annotated[DecisionEngine, Depends(get_engine)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
