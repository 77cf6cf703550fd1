"""The load test's report: speed, where the CPU went, learning against the oracle, the check.

Inputs: Locust's CSV statistics (``locust_stats.csv``, ``locust_stats_history.csv``), the users'
tallies (:mod:`loadtests.tally`), the server's ``/stats`` of every policy at the end, and the CPU
seconds of each process. Outputs: ``report.json`` (every figure), ``report.md`` (the same, to
read) and three plots: ``latency.png`` (p50/p95 per route over time), ``regret.png`` (the bandits'
cumulative regret over time) and ``returns.png`` (the sessions' moving-average return).
This module puts together the parts, one job each: :mod:`loadtests.locust_stats` (parsing),
:mod:`loadtests.oracle`, :mod:`loadtests.check`, :mod:`loadtests.markdown`, :mod:`loadtests.plots`.

**The check** (no reward lost): for every policy the server's counts equal what the clients sent
and were told. Accepted, duplicate, late and unknown rewards as the clients counted them;
decisions; every decision learned exactly once (``sum n == accepted + defaulted``, ``defaulted
== decisions - accepted``, nothing pending); per arm the learned ``n`` and ``reward_sum`` the
clients predict (their accepted rewards plus the default reward of the rest); every deliberate
second reward after an accepted one answered ``duplicate``; for sessions, started, done and
abandoned. A request that failed in transport may or may not have reached the server: each one
widens the affected ranges by one (and the reward sum by that reward), and is reported.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict
from pathlib import Path
from typing import Any

from loadtests.check import Check, check_policy
from loadtests.locust_stats import (
    RouteStats,
    no_answers_by_route,
    read_failures,
    read_history,
    read_stats,
)
from loadtests.markdown import markdown
from loadtests.oracle import bandit_figures, bandit_references, session_figures
from loadtests.plots import plot_latency, plot_regret, plot_returns
from loadtests.scenario import SESSIONS
from loadtests.tally import ClientView

# -- CPU --------------------------------------------------------------------------------------


def cpu_figures(
    seconds: dict[str, float | None],
    processes: dict[str, int],
    window: float,
    requests: int,
    machine_busy: float | None = None,
) -> dict[str, Any]:
    """Per component (locust, api, redis): CPU seconds in the load window, the share of one
    core, CPU seconds per 1000 requests, and which component ran closest to its cores' limit;
    with ``machine_busy`` (CPU seconds the whole machine was busy in the window), how many
    cores everything else on the machine kept busy meanwhile."""
    components: dict[str, Any] = {}
    busiest, busiest_share = None, -1.0
    for name, cpu in seconds.items():
        if cpu is None:
            components[name] = None
            continue
        cores = max(1, processes.get(name, 1))
        share = cpu / window if window > 0 else 0.0
        components[name] = {
            "cpu_seconds": cpu,
            "processes": cores,
            "share_of_one_core": share,
            "cpu_seconds_per_1000_requests": 1000.0 * cpu / requests if requests else None,
        }
        if share / cores > busiest_share:
            busiest, busiest_share = name, share / cores
    ours = sum(entry["cpu_seconds"] for entry in components.values() if entry is not None)
    return {
        "window_seconds": window,
        "requests": requests,
        "cpus": os.cpu_count(),
        "machine_busy_cores": machine_busy / window if machine_busy and window > 0 else None,
        "other_busy_cores": (
            max(0.0, machine_busy - ours) / window if machine_busy and window > 0 else None
        ),
        "components": components,
        "busiest": busiest,
        "busiest_share_of_its_cores": busiest_share if busiest else None,
    }


# -- the whole report -------------------------------------------------------------------------


def build_report(
    run: dict[str, Any],
    out: Path,
    clients: ClientView,
    server: dict[str, dict[str, Any] | None],
    cpu: dict[str, Any],
    problems: list[str],
    exploration: dict[str, float],
) -> dict[str, Any]:
    """Every figure of the run as JSON values; ``passed`` is THE CHECK's verdict."""
    routes, total = read_stats(out / "locust_stats.csv")
    checks: list[Check] = []
    learning: dict[str, Any] = {}
    for key, tally in clients.policies.items():
        stats = server.get(key)
        if stats is None:
            problems.append(f"{key}: the server's stats could not be read")
        else:
            checks += check_policy(key, tally, stats)
        if key == SESSIONS:
            learning[key] = session_figures(tally, stats, exploration.get(key, 0.0))
        else:
            learning[key] = bandit_figures(tally)
    if clients.killed:
        problems.append(f"{clients.killed} visitors were still in flight when Locust gave up")
    if not clients.policies:
        problems.append("no tallies were written by the Locust users")
    tallies = clients.policies.values()
    unanswered = sum(tally.unanswered for tally in tallies)
    if unanswered:
        problems.append(f"{unanswered} requests got no answer on any attempt")
    failed = [check for check in checks if not check.ok]
    retried = sum(tally.retries for tally in tallies)
    lost = sum(t.decide_errors + t.answers["error"] + t.answers["not_found"] for t in tallies)
    failures = read_failures(out / "locust_failures.csv")
    no_answer = no_answers_by_route(failures)

    def figures(route: RouteStats) -> dict[str, Any]:
        unanswered_attempts = no_answer.get(route.name, 0)
        return asdict(route) | {
            "error_rate": route.error_rate,
            "no_answer": unanswered_attempts,
            "errors": route.failures - unanswered_attempts,
        }

    return {
        "run": run,
        "passed": not failed and not problems,
        "problems": problems,
        "routes": [figures(route) for route in routes],
        "total": None if total is None else figures(total),
        "failures": failures,
        "retried": retried,
        "no_answer": sum(tally.no_answer for tally in tallies),
        "failed_for_good": lost,
        "cpu": cpu,
        "learning": learning,
        "bandit_references": bandit_references(),
        "check": [asdict(check) | {"ok": check.ok} for check in checks],
        "clients": {
            "processes": clients.processes,
            "killed": clients.killed,
            "policies": {
                key: {k: v for k, v in tally.to_dict().items() if k != "series"}
                for key, tally in clients.policies.items()
            },
        },
        "server": server,
    }


def write_report(report: dict[str, Any], clients: ClientView, out: Path) -> list[Path]:
    """Write ``report.json``, ``report.md`` and the plots into ``out``; the paths written."""
    history = read_history(out / "locust_stats_history.csv")
    starts = [tally.series["t"][0] for tally in clients.policies.values() if tally.series["t"]]
    t0 = min(starts, default=0.0)
    paths = [
        plot_latency(history, out / "latency.png"),
        plot_regret(clients.policies, t0, out / "regret.png"),
        plot_returns(
            clients.policies.get(SESSIONS),
            t0,
            report["learning"].get(SESSIONS),
            out / "returns.png",
        ),
    ]
    (out / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    (out / "report.md").write_text(markdown(report))
    return [out / "report.md", out / "report.json", *paths]
