"""Prometheus metrics: request latency per route, decisions, rewards and defaults per policy.

With several worker processes ``sdm serve`` sets ``PROMETHEUS_MULTIPROC_DIR`` and ``/metrics``
adds up every process's values (prometheus-client's multiprocess mode).
"""

from __future__ import annotations

import os

from prometheus_client import (
    CONTENT_TYPE_LATEST,
    CollectorRegistry,
    Counter,
    Histogram,
    generate_latest,
    multiprocess,
)

REQUEST_SECONDS = Histogram(
    "sdm_http_request_duration_seconds",
    "HTTP request latency by route.",
    ["method", "route"],
    buckets=(0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5),
)
REQUESTS = Counter(
    "sdm_http_requests", "HTTP requests by route and status.", ["method", "route", "status"]
)
DECISIONS = Counter("sdm_decisions", "Decisions made, by policy and arm.", ["policy", "arm"])
REWARDS = Counter(
    "sdm_rewards",
    "Rewards received, by policy, arm and outcome (accepted, duplicate, late; unknown: no arm).",
    ["policy", "arm", "status"],
)
DEFAULTED = Counter("sdm_default_rewards", "Default rewards applied, by policy.", ["policy"])


def exposition() -> tuple[bytes, str]:
    """The metrics in Prometheus text format, summed over processes in multiprocess mode."""
    if "PROMETHEUS_MULTIPROC_DIR" in os.environ:
        registry = CollectorRegistry()
        multiprocess.MultiProcessCollector(registry)  # type: ignore[no-untyped-call]
        return generate_latest(registry), CONTENT_TYPE_LATEST
    return generate_latest(), CONTENT_TYPE_LATEST
