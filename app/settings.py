"""The service's settings, read from ``SDM_*`` environment variables (pydantic-settings)."""

from __future__ import annotations

import hmac
from functools import cached_property
from pathlib import Path
from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

Scope = Literal["admin", "client"]


class Settings(BaseSettings):
    """Every knob of the service; each one is ``SDM_<NAME>`` in the environment."""

    model_config = SettingsConfigDict(env_prefix="SDM_", frozen=True)

    redis_url: str | None = Field(
        None, description="Redis 6.2+ or Redis Cluster URL; unset: an embedded Redis in data_dir."
    )
    redis_cluster: bool = Field(
        False,
        description="SDM_REDIS_URL is one node (redis://host:port) of a Redis Cluster.",
    )
    data_dir: Path = Field(Path(".sdm"), description="Where the embedded Redis keeps its data.")
    api_keys: str = Field(
        "", description='API keys as "admin:<key>,client:<key>,..."; empty: no auth (loopback).'
    )
    redis_timeout_seconds: float = Field(0.5, gt=0, description="Redis socket timeout.")
    redis_max_connections: int = Field(
        256, gt=0, description="Connections of each API process to Redis (more requests wait)."
    )
    model_refresh_seconds: float = Field(
        0.1, ge=0, description="How long a process decides with its cached model unchecked."
    )
    sweep_interval_seconds: float = Field(
        0.5, gt=0, description="How often each process applies default rewards that are due."
    )
    sweep_batch: int = Field(500, gt=0, description="Default rewards applied per script call.")
    event_retention_seconds: float = Field(
        86_400.0, ge=0, description="How long after its reward wait an event still answers."
    )
    event_log_max_entries: int = Field(
        1_000_000, gt=0, description="Cap of each policy's event log (Redis stream MAXLEN ~)."
    )
    keep_alive_seconds: int = Field(
        75,
        ge=1,
        description="How long an idle client connection stays open. Longer than the idle "
        "time of common client pools and load balancers (60 s), so that they close first: a "
        "request sent as the server closes its connection gets no answer.",
    )
    max_body_bytes: int = Field(1_048_576, gt=0, description="Largest request body accepted.")
    max_arms: int = Field(1000, gt=0, description="Most arms a policy may have.")
    max_context_dim: int = Field(4096, gt=0, description="Largest context dimension.")
    max_states: int = Field(100_000, gt=0, description="Most states of a qlearning policy.")
    personalizer_policy: str = Field(
        "personalizer",
        pattern=r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$",
        description="The policy behind the Personalizer routes (created on first use).",
    )
    personalizer_context_dim: int = Field(
        128, gt=0, le=1024, description="Hashed dimension of the Personalizer action contexts."
    )
    personalizer_max_actions: int = Field(
        50, gt=0, le=1000, description="Most actions of one Personalizer rank request."
    )
    evaluate_max_events: int = Field(
        1_000_000, gt=0, description="Most logged decisions one offline evaluation reads."
    )
    evaluate_min_events: int = Field(
        100, gt=0, description="Fewest rewarded decisions an offline evaluation accepts."
    )
    evaluate_timeout_seconds: float = Field(
        120.0, gt=0, description="Longest an offline evaluation may run."
    )

    @cached_property
    def keys(self) -> dict[str, Scope]:
        """The configured API keys and their scopes."""
        keys: dict[str, Scope] = {}
        for item in filter(None, (part.strip() for part in self.api_keys.split(","))):
            scope, _, key = item.partition(":")
            if scope not in ("admin", "client") or not key:
                raise ValueError('SDM_API_KEYS entries must be "admin:<key>" or "client:<key>"')
            keys[key] = scope  # type: ignore[assignment]
        return keys

    def scope_of(self, key: str | None) -> Scope | None:
        """The scope of ``key``, compared in constant time against every configured key."""
        if key is None:
            return None
        found: Scope | None = None
        for candidate, scope in self.keys.items():
            if hmac.compare_digest(candidate.encode(), key.encode()):
                found = scope
        return found
