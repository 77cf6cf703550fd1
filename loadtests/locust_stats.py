"""Locust's CSV output, parsed: the statistics per route, their history over the run, the
failures (a request left without an answer counted apart from errors)."""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from loadtests.tally import NO_ANSWER


@dataclass(frozen=True)
class RouteStats:
    """One row of ``locust_stats.csv``: a request name (``decide linucb``) or ``Aggregated``."""

    name: str
    requests: int
    failures: int
    requests_per_second: float
    p50_ms: float | None
    p95_ms: float | None
    p99_ms: float | None
    mean_ms: float | None
    max_ms: float | None

    @property
    def error_rate(self) -> float:
        return self.failures / self.requests if self.requests else 0.0


def _number(text: str | None) -> float | None:
    if text is None or text.strip() in ("", "N/A"):
        return None
    value = float(text)
    return value if math.isfinite(value) else None


def read_stats(path: Path) -> tuple[list[RouteStats], RouteStats | None]:
    """The per-name rows of Locust's ``_stats.csv``, sorted by name, and its Aggregated row."""
    routes: list[RouteStats] = []
    total = None
    with path.open(newline="") as file:
        for row in csv.DictReader(file):
            stats = RouteStats(
                name=row["Name"],
                requests=int(row["Request Count"]),
                failures=int(row["Failure Count"]),
                requests_per_second=float(row["Requests/s"]),
                p50_ms=_number(row.get("50%")),
                p95_ms=_number(row.get("95%")),
                p99_ms=_number(row.get("99%")),
                mean_ms=_number(row.get("Average Response Time")),
                max_ms=_number(row.get("Max Response Time")),
            )
            if row["Name"] == "Aggregated":
                total = stats
            else:
                routes.append(stats)
    return sorted(routes, key=lambda r: r.name), total


@dataclass
class History:
    """One name's rows of ``_stats_history.csv``: time, users, requests/s, p50 and p95 over
    Locust's window of the last 10 seconds (None when there were no requests)."""

    t: list[float]
    users: list[int]
    requests_per_second: list[float]
    p50_ms: list[float | None]
    p95_ms: list[float | None]
    total_requests: list[int]
    total_failures: list[int]


def read_history(path: Path) -> dict[str, History]:
    """``_stats_history.csv`` (written with ``--csv-full-history``) per name."""
    history: dict[str, History] = {}
    if not path.exists():
        return history
    with path.open(newline="") as file:
        for row in csv.DictReader(file):
            series = history.setdefault(row["Name"], History([], [], [], [], [], [], []))
            series.t.append(float(row["Timestamp"]))
            series.users.append(int(row["User Count"]))
            series.requests_per_second.append(float(row["Requests/s"]))
            series.p50_ms.append(_number(row["50%"]))
            series.p95_ms.append(_number(row["95%"]))
            series.total_requests.append(int(row["Total Request Count"]))
            series.total_failures.append(int(row["Total Failure Count"]))
    return history


def read_failures(path: Path) -> list[dict[str, Any]]:
    """``_failures.csv``: each distinct failure, its request name and occurrences, and its kind:
    ``no answer`` (no HTTP answer at all) or ``error`` (an HTTP error status)."""
    if not path.exists():
        return []
    with path.open(newline="") as file:
        return [
            {
                "name": row["Name"],
                "error": row["Error"],
                "occurrences": int(row["Occurrences"]),
                "kind": NO_ANSWER if NO_ANSWER in row["Error"] else "error",
            }
            for row in csv.DictReader(file)
        ]


def no_answers_by_route(failures: list[dict[str, Any]]) -> dict[str, int]:
    """Attempts without an answer per request name, with the total under ``Aggregated``."""
    counts: dict[str, int] = {"Aggregated": 0}
    for failure in failures:
        if failure["kind"] == NO_ANSWER:
            counts[failure["name"]] = counts.get(failure["name"], 0) + failure["occurrences"]
            counts["Aggregated"] += failure["occurrences"]
    return counts
