"""``sdm loadtest``: load the service with simulated users and report what happened.

1. With no ``host``: start ``sdm serve`` on a free loopback port, on an embedded Redis in a
   temporary data directory (or on ``redis_url``), with fresh admin and client API keys;
2. create the run's policies (unique names) with the admin key;
3. run Locust headless in a subprocess on :mod:`loadtests.locustfile` (the users get only the
   client key), printing a progress line every few seconds;
4. wait until the server has applied the default reward of every decision left without one
   (``pending == 0``, bounded), then read every policy's ``/stats``;
5. write the report (:mod:`loadtests.report`) into ``out``: throughput and latency per route,
   the CPU of Locust, the API processes and Redis per 1000 requests, regret against the
   simulator's oracle, and THE CHECK that no reward was lost.

From Python: ``run_loadtest(LoadtestOptions(users=50, duration=60, out=Path("report")))``.
"""

from __future__ import annotations

import contextlib
import csv
import importlib.util
import os
import resource
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx

from loadtests import html_report, processes
from loadtests.report import build_report, cpu_figures, write_report
from loadtests.scenario import CONFIG_ENV, TALLY_ENV, RunConfig, Timings, policy_bodies
from loadtests.tally import read_tallies, tally_files

HERE = Path(__file__).resolve().parent
LOCUSTFILE = HERE / "locustfile.py"
#: Files of a previous run in ``out`` that this run replaces.
OUTPUTS = (
    "locust_*.csv",
    "tally*.json",
    "report.md",
    "report.json",
    "report.html",
    "*.png",
    "*.log",
)
#: Seconds Locust may take beyond ``duration`` (start, stop timeout, visitors in flight).
LOCUST_GRACE = 150.0
#: Seconds a stopped user may finish its task in (tasks only start visitors: they are short).
STOP_TIMEOUT = 30


class LoadtestError(Exception):
    """Bad options, or a service that cannot be reached or set up: nothing was measured."""


@dataclass
class LoadtestOptions:
    """The options of ``sdm loadtest`` (see its ``--help``)."""

    host: str | None = None
    users: int = 50
    spawn_rate: float = 10.0
    duration: float = 60.0
    workers: int = 1
    redis_url: str | None = None
    api_key: str | None = None
    client_key: str | None = None
    out: Path = Path("loadtest-report")
    locust_processes: int = 1
    think_time: float = 0.2
    seed: int = 0
    progress_every: float = 5.0
    timings: Timings = field(default_factory=Timings)


@dataclass
class LoadtestResult:
    passed: bool
    report: dict[str, Any]
    files: list[Path]


def check_options(options: LoadtestOptions) -> None:
    """Raise :class:`LoadtestError` naming the option for anything that cannot run."""
    if options.users < 1:
        raise LoadtestError(f"--users must be at least 1, got {options.users}")
    if options.spawn_rate <= 0:
        raise LoadtestError(f"--spawn-rate must be positive, got {options.spawn_rate}")
    if options.duration < 1:
        raise LoadtestError(f"--duration must be at least 1 second, got {options.duration}")
    if options.workers < 1:
        raise LoadtestError(f"--workers must be at least 1, got {options.workers}")
    if options.locust_processes < 1:
        raise LoadtestError(
            f"--locust-processes must be at least 1, got {options.locust_processes}"
        )
    if options.think_time <= 0:
        raise LoadtestError(f"--think-time must be positive, got {options.think_time}")
    if options.host is not None:
        if not options.host.startswith(("http://", "https://")):
            raise LoadtestError(
                f"--host must be a URL such as http://host:8000, got {options.host}"
            )
        if options.workers != 1:
            raise LoadtestError(
                "--workers is for the service started here; leave it out with --host"
            )
    if importlib.util.find_spec("locust") is None:
        raise LoadtestError("locust is not installed: pip install '.[loadtest]' (in the checkout)")


def run_loadtest(options: LoadtestOptions, echo: Callable[[str], None] = print) -> LoadtestResult:
    """Run one load test (see the module docstring); the report's files are in ``options.out``."""
    check_options(options)
    out = options.out
    out.mkdir(parents=True, exist_ok=True)
    for pattern in OUTPUTS:
        for stale in out.glob(pattern):
            stale.unlink()
    timings = Timings(**{**vars(options.timings), "think_time": options.think_time})
    scratch = Path(tempfile.mkdtemp(prefix="sdm-loadtest-"))
    service: processes.Service | None = None
    try:
        admin_key, client_key = options.api_key, options.client_key or options.api_key
        if options.host is None:
            admin_key, client_key = secrets.token_urlsafe(24), secrets.token_urlsafe(24)
            service = processes.Service(
                scratch / "data",
                out / "service.log",
                options.workers,
                options.redis_url,
                {"SDM_API_KEYS": f"admin:{admin_key},client:{client_key}"},
            )
            backend = "embedded Redis" if options.redis_url is None else options.redis_url
            echo(f"starting sdm serve ({options.workers} worker(s), {backend}) ...")
            try:
                service.start()
            except (RuntimeError, TimeoutError) as error:
                raise LoadtestError(str(error)) from None
        url = service.url if service is not None else str(options.host).rstrip("/")
        headers = {"X-API-Key": admin_key} if admin_key else {}
        with httpx.Client(base_url=url, headers=headers, timeout=10) as admin:
            return measure(options, timings, url, admin, client_key, service, echo)
    finally:
        if service is not None:
            service.stop()
        shutil.rmtree(scratch, ignore_errors=True)


def create_policies(admin: httpx.Client, timings: Timings) -> dict[str, dict[str, Any]]:
    """Create the run's policies under a fresh prefix; their bodies by algorithm."""
    prefix = f"lt-{time.strftime('%Y%m%d-%H%M%S')}-{secrets.token_hex(2)}"
    bodies = policy_bodies(prefix, timings)
    for body in bodies.values():
        try:
            response = admin.post("/v1/policies", json=body)
        except httpx.HTTPError as error:
            raise LoadtestError(f"cannot reach the service at {admin.base_url}: {error}") from None
        if response.status_code != 201:
            hint = " (pass the admin key with --api-key)" if response.status_code == 401 else ""
            raise LoadtestError(
                f"creating policy {body['name']}: HTTP {response.status_code}{hint}: "
                f"{response.text[:300]}"
            )
    return bodies


def measure(
    options: LoadtestOptions,
    timings: Timings,
    url: str,
    admin: httpx.Client,
    client_key: str | None,
    service: processes.Service | None,
    echo: Callable[[str], None],
) -> LoadtestResult:
    out = options.out
    bodies = create_policies(admin, timings)
    names = {key: str(body["name"]) for key, body in bodies.items()}
    config = RunConfig(policies=names, client_key=client_key, seed=options.seed, timings=timings)
    problems: list[str] = []
    started_at = time.strftime("%Y-%m-%d %H:%M:%S %Z")

    redis_url = options.redis_url
    pids: dict[str, list[int]] = {}
    locust_seen: dict[int, float] = {}  # the last CPU seconds seen of each Locust process

    def sample_cpu() -> dict[str, float | None]:
        """CPU seconds so far of each component, over the pids found at the first sample
        (uvicorn's workers and Locust's processes do not change during the run)."""
        redis: float | None = None
        if service is not None and service.redis_pid is not None:
            redis = processes.cpu_seconds(service.redis_pid)
        elif redis_url is not None:
            redis = processes.redis_cpu_seconds(redis_url)
        if not pids:
            pids["locust"] = processes.descendants(locust.pid)
            pids["api"] = service.api_pids() if service is not None else []
        for pid in pids["locust"]:
            if processes.alive(pid):  # Locust's workers may outlive its master
                locust_seen[pid] = processes.cpu_seconds(pid, reaped=False)
        return {
            "machine": processes.machine_busy_seconds(),
            "locust": sum(locust_seen.values()),
            "api": sum(map(processes.cpu_seconds, pids["api"])) if service is not None else None,
            "redis": redis,
        }

    def locust_running() -> bool:
        # Locust's master (2.48) can exit before the workers it forked have finished.
        return locust.poll() is None or any(map(processes.alive, pids.get("locust", [])))

    tally_base = out / "tally.json"
    env = {
        **os.environ,
        CONFIG_ENV: config.to_json(),
        TALLY_ENV: str(tally_base),
        "PYTHONPATH": os.pathsep.join(
            [str(HERE.parent), *filter(None, [os.environ.get("PYTHONPATH")])]
        ),
    }
    command = [
        sys.executable, "-m", "locust", "-f", str(LOCUSTFILE), "--headless",
        "-u", str(options.users), "-r", f"{options.spawn_rate:g}",
        "-t", f"{max(1, round(options.duration))}s", "--host", url,
        "--csv", str(out / "locust"), "--csv-full-history", "--only-summary",
        "--stop-timeout", str(STOP_TIMEOUT), "--exit-code-on-error", "0",
    ]  # fmt: skip
    if options.locust_processes > 1:
        command += ["--processes", str(options.locust_processes)]
    echo(
        f"running Locust: {options.users} users (spawn rate {options.spawn_rate:g}/s) for "
        f"{options.duration:g} s against {url}; policies {', '.join(names.values())}"
    )
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    with (out / "locust.log").open("wb") as log:
        locust = subprocess.Popen(
            command, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True
        )
    start = time.monotonic()
    deadline = start + options.duration + LOCUST_GRACE
    baseline: dict[str, float | None] | None = None
    end: dict[str, float | None] = {}
    baseline_at = end_at = start
    next_progress = start + options.progress_every
    history = out / "locust_stats_history.csv"
    try:
        while locust_running():
            time.sleep(0.2)
            now = time.monotonic()
            if baseline is None and load_started(history):
                baseline, baseline_at = sample_cpu(), now
            if now >= next_progress:
                echo(progress_line(history, now - start, options.duration))
                next_progress += options.progress_every
            if now > deadline:
                problems.append(f"Locust still running {LOCUST_GRACE:.0f} s after the end; killed")
                os.killpg(locust.pid, signal.SIGKILL)
                break
            if baseline is not None:
                end, end_at = sample_cpu(), now  # the last sample before Locust exits
            if locust.poll() is not None and baseline is None:
                break  # it ended before the load started
    finally:
        if locust.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(locust.pid, signal.SIGKILL)
        locust.wait()
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    # One process: everything it used, from the kernel; several: the last samples of each.
    locust_total = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if options.locust_processes > 1:
        locust_total = sum(locust_seen.values())
    if locust.returncode != 0:
        problems.append(f"Locust exited with code {locust.returncode} (see locust.log)")

    clients = read_tallies(tally_files(tally_base))
    server = drain(admin, names, timings, echo)
    requests = total_requests(out / "locust_stats.csv")
    cpu: dict[str, Any]
    if baseline is None:
        problems.append("Locust never started the load (see locust.log)")
        cpu = cpu_figures({}, {}, 0.0, requests)
    else:
        seconds: dict[str, float | None] = {}
        for component in ("locust", "api", "redis"):
            first, last = baseline.get(component), end.get(component)
            if component == "locust" and first is not None:
                last = locust_total  # everything it used, reaped forks included
            seconds[component] = None if first is None or last is None else last - first
        cores = {
            "locust": options.locust_processes + (1 if options.locust_processes > 1 else 0),
            "api": options.workers,
            "redis": 1,
        }
        machine = float(end.get("machine") or 0.0) - float(baseline.get("machine") or 0.0)
        cpu = cpu_figures(seconds, cores, end_at - baseline_at, requests, machine)

    target = url
    if service is not None:
        backend = "an embedded Redis" if redis_url is None else f"Redis at {redis_url}"
        target = f"sdm serve ({options.workers} worker(s)) on {backend}"
    run = {
        "started_at": started_at,
        "target": target,
        "host": url,
        "users": options.users,
        "spawn_rate": options.spawn_rate,
        "duration": options.duration,
        "workers": options.workers if service is not None else None,
        "locust_processes": options.locust_processes,
        "think_time": timings.think_time,
        "reward_wait": timings.reward_wait,
        "seed": options.seed,
        "cpus": os.cpu_count(),
        "policies": names,
        "locust_exit_code": locust.returncode,
        "timings": vars(timings),
    }
    exploration = {key: float(body.get("exploration", 0.0)) for key, body in bodies.items()}
    report = build_report(run, out, clients, server, cpu, problems, exploration)
    files = [*write_report(report, clients, out), html_report.write_html(out)]
    for line in summary_lines(report):
        echo(line)
    echo(f"report: {out / 'report.md'}")
    return LoadtestResult(passed=bool(report["passed"]), report=report, files=files)


def load_started(history: Path) -> bool:
    """Whether Locust has written its first row of statistics (the users are starting)."""
    try:
        with history.open() as file:
            return sum(1 for _ in zip(range(2), file, strict=False)) >= 2
    except FileNotFoundError:
        return False


def progress_line(history: Path, elapsed: float, duration: float) -> str:
    """``  15 s / 60 s  users 50  640 req/s  ...`` from Locust's latest aggregated row."""
    row: dict[str, str] | None = None
    with contextlib.suppress(FileNotFoundError, csv.Error), history.open(newline="") as file:
        for candidate in csv.DictReader(file):
            if candidate.get("Name") == "Aggregated":
                row = candidate
    head = f"{elapsed:5.0f} s / {duration:g} s"
    if row is None:
        return f"{head}  starting"
    phase = "" if elapsed <= duration else "  (finishing the visitors in flight)"
    return (
        f"{head}  users {row['User Count']}  {float(row['Requests/s']):.0f} req/s  "
        f"p50 {row['50%']} ms  p95 {row['95%']} ms  requests {row['Total Request Count']}  "
        f"failures {row['Total Failure Count']}{phase}"
    )


def total_requests(stats: Path) -> int:
    with contextlib.suppress(FileNotFoundError), stats.open(newline="") as file:
        for row in csv.DictReader(file):
            if row["Name"] == "Aggregated":
                return int(row["Request Count"])
    return 0


def drain(
    admin: httpx.Client,
    names: dict[str, str],
    timings: Timings,
    echo: Callable[[str], None],
) -> dict[str, dict[str, Any] | None]:
    """Poll every policy's ``/stats`` until nothing is pending (the server has learned the
    default reward of every decision left without one), for at most the reward wait plus 30 s;
    the last stats of each policy (None if unreadable)."""
    deadline = time.monotonic() + timings.reward_wait + 30.0
    stats: dict[str, dict[str, Any] | None] = {}
    announced = False
    while True:
        for key, name in names.items():
            try:
                response = admin.get(f"/v1/policies/{name}/stats")
                stats[key] = response.json() if response.status_code == 200 else None
            except (httpx.HTTPError, ValueError):
                stats[key] = None
        pending = sum(int(s["pending"]) for s in stats.values() if s is not None)
        if pending == 0 and all(s is not None for s in stats.values()):
            return stats
        if time.monotonic() > deadline:
            echo(f"still {pending} rewards pending after the wait; reporting as is")
            return stats
        if not announced:
            echo(f"waiting for {pending} pending decisions to get their default reward ...")
            announced = True
        time.sleep(0.5)


def summary_lines(report: dict[str, Any]) -> list[str]:
    """The run in a few lines for the terminal; the full figures are in report.md."""
    lines = []
    total = report["total"]
    if total:
        lines.append(
            f"throughput {total['requests_per_second']:.0f} req/s, {total['requests']} "
            f"requests, error rate {100 * total['error_rate']:.3f}%"
        )
    for route in report["routes"]:
        lines.append(
            f"  {route['name']:<18} {route['requests_per_second']:7.1f} req/s  p50 "
            f"{route['p50_ms']} ms  p95 {route['p95_ms']} ms  p99 {route['p99_ms']} ms"
        )
    components = report["cpu"]["components"]
    per_1000 = [
        f"{name} {entry['cpu_seconds_per_1000_requests']:.2f}"
        for name, entry in components.items()
        if entry is not None and entry["cpu_seconds_per_1000_requests"] is not None
    ]
    if per_1000:
        lines.append("CPU s per 1000 requests: " + ", ".join(per_1000))
    for key, figures in report["learning"].items():
        if "cumulative_regret" in figures:
            rate = figures["reward_rate"]
            lines.append(
                f"  {key:<10} regret {figures['cumulative_regret']:.1f} over "
                f"{figures['decisions']} decisions, "
                + ("" if rate is None else f"{100 * rate:.1f}% of the oracle's reward")
            )
        elif figures.get("mean_return") is not None:
            lines.append(
                f"  {key:<10} mean return {figures['mean_return']:.2f} (last third "
                f"{figures['mean_return_last_third']:.2f}) over {figures['sampled_sessions']} "
                f"sessions; optimum {figures['optimum_return']:.3f}, myopic "
                f"{figures['myopic_return']:.3f}"
            )
    failed = [c for c in report["check"] if not c["ok"]]
    for check in failed:
        lines.append(
            f"  FAIL {check['policy']}: {check['quantity']}: clients {check['low']:g}"
            + ("" if check["low"] == check["high"] else f" to {check['high']:g}")
            + f", server {check['server']:g}"
        )
    lines.extend(f"  problem: {problem}" for problem in report["problems"])
    lines.append(f"THE CHECK (no reward lost): {'PASS' if report['passed'] else 'FAIL'}")
    return lines
