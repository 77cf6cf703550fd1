"""The service's settings, read from ``SDM_*`` environment variables (pydantic-settings)."""

from __future__ import annotations

import hmac
from functools import cached_property
from pathlib import Path
from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

Scope = Literal["admin", "client"]
#: Shortest API key accepted: guessing a key of 16 random URL-safe characters is out of reach.
MIN_KEY_LENGTH = 16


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
    public_docs: bool | None = Field(
        None,
        description="/docs, /redoc and /openapi.json without a key; unset: only when no keys "
        "are configured.",
    )
    public_metrics: bool | None = Field(
        None,
        description="/metrics (which names policies and arms) without a key; unset: only when "
        "no keys are configured.",
    )
    allowed_hosts: str = Field(
        "",
        description="Host header names accepted besides loopback ones (comma-separated). "
        "Without keys only loopback names and these are served (DNS rebinding); with keys, if "
        "set, only these.",
    )
    bind_host: str = Field(
        "127.0.0.1", description="The address sdm serve listens on (set by sdm serve)."
    )
    worker_healthcheck_seconds: int = Field(
        30,
        ge=1,
        description="How long a starting worker may take to answer uvicorn's health check "
        "before it is killed and started again.",
    )
    max_body_bytes: int = Field(1_048_576, gt=0, description="Largest request body accepted.")
    max_log_entry_bytes: int = Field(
        65_536,
        gt=0,
        description="Largest log entry of one decision, its context included (a decide or "
        "rank whose context makes it larger is refused with 413): with "
        "SDM_EVENT_LOG_MAX_ENTRIES, what one policy's log can hold at most.",
    )
    max_arms: int = Field(1000, gt=0, description="Most arms a policy may have.")
    max_context_dim: int = Field(
        256,
        gt=0,
        description="Largest context dimension: a reward with a dense context costs Redis "
        "O(d^2) work (see docs/deployment.md#limits).",
    )
    max_states: int = Field(
        5_000,
        gt=0,
        description="Most states of a qlearning policy: each process re-reads the table when "
        "it moves (see docs/deployment.md#limits).",
    )
    max_model_numbers: int = Field(
        2**21,
        gt=0,
        description="Most numbers in one policy's model: K d^2 for LinUCB (d^2 with a shared "
        "model), n_states K for qlearning (16 MiB).",
    )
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
        """The configured API keys and their scopes; ``ValueError`` naming the entry at fault
        for anything but ``scope:key`` entries with distinct keys of at least
        :data:`MIN_KEY_LENGTH` characters and no whitespace."""
        keys: dict[str, Scope] = {}
        if not self.api_keys.strip():
            return keys
        for position, item in enumerate(self.api_keys.split(","), start=1):
            scope, colon, key = item.strip().partition(":")
            where = f"SDM_API_KEYS entry {position}"
            if scope not in ("admin", "client") or not colon:
                raise ValueError(f'{where} must be "admin:<key>" or "client:<key>"')
            if key != key.strip() or any(c.isspace() for c in key):
                raise ValueError(f"{where}: the key contains whitespace")
            if len(key) < MIN_KEY_LENGTH:
                raise ValueError(
                    f"{where}: the key has {len(key)} characters; keys need at least "
                    f"{MIN_KEY_LENGTH}, e.g. from `openssl rand -hex 24`"
                )
            if key in keys:
                raise ValueError(f"{where}: the key is listed twice; give each scope its own key")
            keys[key] = scope  # type: ignore[assignment]
        return keys

    @property
    def docs_are_public(self) -> bool:
        return not self.keys if self.public_docs is None else self.public_docs

    @property
    def metrics_are_public(self) -> bool:
        return not self.keys if self.public_metrics is None else self.public_metrics

    def scope_of(self, key: str | None) -> Scope | None:
        """The scope of ``key``, compared in constant time against every configured key."""
        if key is None:
            return None
        found: Scope | None = None
        for candidate, scope in self.keys.items():
            if hmac.compare_digest(candidate.encode(), key.encode()):
                found = scope
        return found
