"""The service benchmark's cells (one measured case against its no-op reference) and the table
and summary it prints (see ``benchmarks/service.py``)."""

from __future__ import annotations

import statistics
from dataclasses import dataclass, field

from service_wrk import WrkRun

THROUGHPUT_BAR, P99_BAR = 0.60, 2.0


# -- cells and the table ----------------------------------------------------------------------


@dataclass
class Cell:
    route: str  # noop | decide | rank | reward
    policy: str  # "" for the no-op
    backend: str  # embedded | external (for the no-op: the group it was measured in)
    workers: int
    connections: int
    requests: int
    seconds: float
    rps: float
    p50_ms: float
    p99_ms: float
    api_cpu: float  # % of one core, all API processes together
    redis_cpu: float | None
    wrk_cpu: float
    idle: float  # % of the machine
    wrk_us_per_request: float
    api_us_per_request: float  # API CPU per request: steadier than req/s on a busy machine
    redis_us_per_request: float | None
    redis_fork_cpu: float  # % of one core: Redis's RDB-saving children that ended in the cell
    worker_cpu: list[float]  # % of one core per busy API process, busiest first
    errors: dict[str, int] = field(default_factory=dict)
    note: str = ""
    throughput_ratio: float | None = None
    p99_ratio: float | None = None
    cpu_ratio: float | None = None  # API CPU per request over the no-op's

    @property
    def label(self) -> str:
        return "no-op" if self.route == "noop" else f"{self.route} {self.policy}"

    def meets_bar(self) -> bool | None:
        """Whether the DESIGN bar holds against the adjacent no-op (None for the no-op)."""
        if self.throughput_ratio is None or self.p99_ratio is None or self.policy == "personalizer":
            return None
        return self.throughput_ratio >= THROUGHPUT_BAR and self.p99_ratio <= P99_BAR


def make_cell(
    run: WrkRun,
    route: str,
    policy: str,
    backend: str,
    workers: int,
    connections: int,
) -> Cell:
    seconds = max(run.seconds, 1e-9)
    redis = run.cpu.get("redis")
    return Cell(
        route=route,
        policy=policy,
        backend=backend,
        workers=workers,
        connections=connections,
        requests=run.requests,
        seconds=run.seconds,
        rps=run.requests / seconds,
        p50_ms=run.p50_ms,
        p99_ms=run.p99_ms,
        api_cpu=100 * run.cpu["api"] / seconds,
        redis_cpu=None if redis is None else 100 * redis / seconds,
        wrk_cpu=100 * run.wrk_cpu / seconds,
        idle=100 * run.idle,
        wrk_us_per_request=1e6 * run.wrk_cpu / max(run.requests, 1),
        api_us_per_request=1e6 * run.cpu["api"] / max(run.requests, 1),
        redis_us_per_request=None if redis is None else 1e6 * redis / max(run.requests, 1),
        redis_fork_cpu=100 * run.cpu["redis forks"] / seconds,
        worker_cpu=sorted(
            (
                100 * v / seconds
                for k, v in run.cpu.items()
                if k.startswith("api ") and 100 * v / seconds >= 2
            ),
            reverse=True,
        ),
        errors=run.errors,
    )


def print_table(cells: list[Cell]) -> None:
    header = (
        f"{'W':>1} {'C':>3} {'redis':<8} {'route':<14} {'req/s':>7} {'p50 ms':>7} {'p99 ms':>7} "
        f"{'thr/noop':>8} {'p99/noop':>8} {'api%':>5} {'redis%':>6} {'wrk%':>5} {'idle%':>5} "
        f"{'api us/r':>8} {'rds us/r':>8} {'wrk us/r':>8} {'s':>4}  note"
    )
    print(header)
    print("-" * len(header))
    previous: tuple[int, int, str] | None = None
    for c in cells:
        group = (c.workers, c.connections, c.backend)
        if previous is not None and group != previous:
            print()
        previous = group
        ratio = "" if c.throughput_ratio is None else f"{c.throughput_ratio:.2f}"
        p99 = "" if c.p99_ratio is None else f"{c.p99_ratio:.2f}"
        mark = {None: "", True: "ok", False: "MISS"}[c.meets_bar()]
        fork = f"rdb-fork {c.redis_fork_cpu:.0f}%" if c.redis_fork_cpu >= 0.5 else ""
        split = "/".join(f"{v:.0f}" for v in c.worker_cpu)
        split = f"workers {split}%" if c.workers > 1 else ""
        errors = (f"{k}={v}" for k, v in c.errors.items())
        note = " ".join(filter(None, [mark, split, c.note, fork, *errors]))
        redis = "" if c.redis_cpu is None else f"{c.redis_cpu:.0f}"
        redis_us = "" if c.redis_us_per_request is None else f"{c.redis_us_per_request:.0f}"
        print(
            f"{c.workers:>1} {c.connections:>3} {c.backend:<8} {c.label:<14} {c.rps:>7.0f} "
            f"{c.p50_ms:>7.2f} {c.p99_ms:>7.2f} {ratio:>8} {p99:>8} {c.api_cpu:>5.0f} "
            f"{redis:>6} {c.wrk_cpu:>5.0f} {c.idle:>5.0f} {c.api_us_per_request:>8.0f} "
            f"{redis_us:>8} {c.wrk_us_per_request:>8.1f} "
            f"{c.seconds:>4.1f}  {note}"
        )


def print_summary(cells: list[Cell]) -> None:
    rated = [c for c in cells if c.throughput_ratio is not None and c.p99_ratio is not None]
    if not rated:
        return
    print(f"\nDESIGN bar: throughput >= {THROUGHPUT_BAR:.0%} of the no-op, p99 <= {P99_BAR:.0f}x")
    for route in ("decide", "reward"):
        for backend in sorted({c.backend for c in rated}):
            group = [c for c in rated if c.route == route and c.backend == backend]
            if not group:
                continue
            met = [c for c in group if c.meets_bar()]
            throughput = [c.throughput_ratio for c in group if c.throughput_ratio is not None]
            p99 = [c.p99_ratio for c in group if c.p99_ratio is not None]
            cpu = [c.cpu_ratio for c in group if c.cpu_ratio is not None]
            print(
                f"  {route:<6} {backend:<8}: {len(met)}/{len(group)} cells meet the bar; "
                f"throughput ratio {min(throughput):.2f}..{max(throughput):.2f}, "
                f"p99 ratio {min(p99):.2f}..{max(p99):.2f}, "
                f"API CPU per request {statistics.median(cpu):.1f}x the no-op's (median)"
            )
