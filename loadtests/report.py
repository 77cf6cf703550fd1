"""The load test's report: speed, where the CPU went, learning against the oracle, the check.

Inputs: Locust's CSV statistics (``locust_stats.csv``, ``locust_stats_history.csv``), the users'
tallies (:mod:`loadtests.tally`), the server's ``/stats`` of every policy at the end, and the CPU
seconds of each process. Outputs: ``report.json`` (every figure), ``report.md`` (the same, to
read) and three plots: ``latency.png`` (p50/p95 per route over time), ``regret.png`` (the bandits'
cumulative regret over time) and ``returns.png`` (the sessions' moving-average return).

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

import csv
import json
import math
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from loadtests.scenario import ENV_SEED, N_PAGES, SESSIONS
from loadtests.tally import NO_ANSWER, ClientView, PolicyTally
from sdm_core import dp
from sdm_core.envs import ContextualVisitors, LandingPageMDP, all_visitors
from sdm_core.simulation.episodes import reference_values

FloatArray = np.ndarray[Any, np.dtype[np.float64]]
#: Share of the run's decisions (first and last) compared to show learning.
EDGE_SHARE = 0.2
#: Sessions averaged by the moving-average return.
RETURN_WINDOW = 200


# -- Locust's CSV statistics ------------------------------------------------------------------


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


# -- the oracle's figures ---------------------------------------------------------------------


def bandit_references() -> dict[str, float]:
    """Exact per-visitor means over the whole visitor population: the oracle (best page for each
    visitor), the best single page (what a context-free policy can reach) and a uniform choice."""
    env = ContextualVisitors.random(n_pages=N_PAGES, seed=ENV_SEED, link="linear")
    X, weights = all_visitors()
    mu = env.profits * (X @ env.theta.T)
    return {
        "oracle": float(weights @ mu.max(axis=1)),
        "best_single_page": float((weights @ mu).max()),
        "uniform": float(weights @ mu.mean(axis=1)),
    }


def session_references() -> dict[str, float]:
    """Exact returns on the landing-page MDP: optimal, myopic, and uniform (the policy before
    learning: every Q is 0, so the greedy choice is a tie split evenly)."""
    model = LandingPageMDP().model()
    refs = reference_values(model)
    n_states, n_actions = model.R.shape
    uniform = np.full((n_states, n_actions), 1.0 / n_actions)
    return {
        "optimum": refs.optimum,
        "myopic": refs.myopic,
        "uniform": model.expected_return(dp.policy_evaluation(model.P, model.R, uniform, 1.0)),
    }


def _mean(values: FloatArray) -> float | None:
    return float(values.mean()) if values.size else None


def bandit_figures(tally: PolicyTally) -> dict[str, Any]:
    """Online regret of one bandit policy: per decision, the expected reward of the best arm
    minus that of the chosen arm (pseudo-regret, notes §2.1 Eq. 2), exact from the simulator."""
    s = {name: np.asarray(column, dtype=float) for name, column in tally.series.items()}
    n = s["t"].size
    regret = s["best"] - s["chosen"]
    edge = max(1, int(EDGE_SHARE * n))
    oracle = _mean(s["best"])
    mean_reward = _mean(s["chosen"])
    return {
        "decisions": n,
        "mean_reward": mean_reward,
        "observed_reward": _mean(s["reward"]),
        "policy_expected_reward": _mean(s["expected"]),
        "oracle_reward": oracle,
        "uniform_reward": _mean(s["uniform"]),
        "reward_rate": mean_reward / oracle if mean_reward is not None and oracle else None,
        "cumulative_regret": float(regret.sum()),
        "regret_per_decision": _mean(regret),
        "regret_per_decision_first": _mean(regret[:edge]),
        "regret_per_decision_last": _mean(regret[-edge:]),
        "mean_reward_last": _mean(s["chosen"][-edge:]),
    }


def learned_q(stats: dict[str, Any], n_states: int, arms: Sequence[str]) -> FloatArray:
    """The Q-table of a qlearning policy's ``/stats`` (states never learned in stay 0)."""
    Q = np.zeros((n_states, len(arms)))
    for state, entry in (stats.get("states") or {}).items():
        Q[int(state)] = [entry["q"][arm] for arm in arms]
    return Q


def q_policy_values(Q: FloatArray, exploration: float) -> tuple[float, float]:
    """The exact returns of the greedy policy of ``Q`` (ties split evenly, as the service
    splits them) and of the epsilon-greedy behaviour policy the service decides with."""
    model = LandingPageMDP().model()
    best = Q.max(axis=1, keepdims=True) == Q
    greedy = best / best.sum(axis=1, keepdims=True)
    behaviour = (1.0 - exploration) * greedy + exploration / Q.shape[1]
    values = [
        model.expected_return(dp.policy_evaluation(model.P, model.R, pi, 1.0))
        for pi in (greedy, behaviour)
    ]
    return values[0], values[1]


def session_figures(
    tally: PolicyTally, stats: dict[str, Any] | None, exploration: float
) -> dict[str, Any]:
    """Returns of the sessions against the MDP's exact optimum: the sessions not marked at
    arrival to be abandoned (an unbiased sample of the behaviour policy), their regret by the
    performance-difference lemma, and the exact value of the server's learned Q-table."""
    s = {name: np.asarray(column, dtype=float) for name, column in tally.series.items()}
    sampled = (s["sample"] > 0) & (s["done"] > 0)
    returns, regret = s["return"][sampled], s["regret"][sampled]
    third = max(1, returns.size // 3)
    figures: dict[str, Any] = {
        "sessions": int(s["t"].size),
        "sampled_sessions": int(returns.size),
        "mean_return": _mean(returns),
        "mean_return_first_third": _mean(returns[:third]),
        "mean_return_last_third": _mean(returns[-third:]),
        "regret_per_session": _mean(regret),
        "mean_steps": _mean(s["steps"][sampled]),
        **{f"{key}_return": value for key, value in session_references().items()},
        "greedy_value": None,
        "behaviour_value": None,
    }
    if stats is not None:
        env = LandingPageMDP()
        Q = learned_q(stats, env.n_states, env.action_names)
        figures["greedy_value"], figures["behaviour_value"] = q_policy_values(Q, exploration)
    return figures


# -- the check --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Check:
    """One quantity: the range the clients' tallies allow and what the server reports."""

    policy: str
    quantity: str
    low: float
    high: float
    server: float

    @property
    def ok(self) -> bool:
        slack = 1e-9 * max(1.0, abs(self.low), abs(self.high))
        return self.low - slack <= self.server <= self.high + slack

    @property
    def expected(self) -> str:
        return _g(self.low) if self.low == self.high else f"{_g(self.low)} to {_g(self.high)}"


def _g(value: float) -> str:
    return f"{value:.6g}" if value != int(value) else str(int(value))


def check_policy(key: str, tally: PolicyTally, stats: dict[str, Any]) -> list[Check]:
    """Every quantity of the check for one policy (see the module docstring)."""
    rewards = stats["rewards"]
    arms = list(stats["arms"])
    a = tally.answers
    unsettled = tally.unsettled  # first rewards that failed in transport
    repeat_errors = tally.unsettled_repeats
    learned = sum(stats["arms"][arm]["n"] for arm in arms)
    checks = [
        Check(
            key,
            "decisions",
            tally.decisions,
            tally.decisions + tally.decide_errors,
            stats["decisions"],
        ),
        Check(
            key, "rewards accepted", a["accepted"], a["accepted"] + unsettled, rewards["accepted"]
        ),
        Check(
            key,
            "rewards duplicate",
            a["duplicate"],
            a["duplicate"] + unsettled + repeat_errors,
            rewards["duplicate"],
        ),
        Check(
            key, "rewards late", a["late"], a["late"] + unsettled + repeat_errors, rewards["late"]
        ),
        Check(key, "rewards unknown (404)", a["not_found"], a["not_found"], rewards["unknown"]),
        Check(
            key,
            "defaulted = decisions - accepted",
            tally.decisions - a["accepted"] - unsettled,
            tally.decisions + tally.decide_errors - a["accepted"],
            rewards["defaulted"],
        ),
        Check(
            key,
            "learned n = accepted + defaulted",
            learned,
            learned,
            rewards["accepted"] + rewards["defaulted"],
        ),
        Check(key, "learned n = decisions", stats["decisions"], stats["decisions"], learned),
        Check(key, "pending at the end", 0, 0, stats["pending"]),
        Check(key, "second rewards not duplicate", 0, 0, tally.bad_repeats),
    ]
    for k, arm in enumerate(arms):
        n, total = tally.arm_decisions[k], tally.arm_reward_sum[k]
        checks.append(
            Check(key, f"learned n[{arm}]", n, n + tally.decide_errors, stats["arms"][arm]["n"])
        )
        checks.append(
            Check(
                key,
                f"learned reward_sum[{arm}]",
                total - tally.unsettled_reward,
                total + tally.unsettled_reward,
                stats["arms"][arm]["reward_sum"],
            )
        )
    sessions = stats.get("sessions")
    if sessions is not None:
        c = tally.sessions
        ended_by_server = c["abandoned"] + c["late"]
        checks += [
            Check(
                key,
                "sessions started",
                c["started"],
                c["started"] + tally.decide_errors,
                sessions["started"],
            ),
            Check(key, "sessions done", c["done"], c["done"] + c["open"], sessions["done"]),
            Check(
                key,
                "sessions abandoned",
                ended_by_server,
                ended_by_server + c["open"],
                sessions["abandoned"],
            ),
        ]
    return checks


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


def _ms(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.0f}"


def _f(value: float | None, digits: int = 3) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


def markdown(report: dict[str, Any]) -> str:
    """``report.md``: the figures of :func:`build_report` to read, with the plots."""
    run, verdict = report["run"], "PASS" if report["passed"] else "FAIL"
    lines = [
        f"# sdm load test: {verdict}",
        "",
        f"{run['started_at']}: {run['users']} users (spawn rate {run['spawn_rate']}/s) for "
        f"{run['duration']:g} s against {run['target']}; {run['locust_processes']} Locust "
        f"process(es), {run['cpus']} CPUs on this machine. Policies: "
        + ", ".join(f"`{name}`" for name in run["policies"].values())
        + f". Reward wait {run['reward_wait']:g} s.",
        "",
        "## Throughput and latency",
        "",
        "| route | requests | no answer | errors | req/s | p50 ms | p95 ms | p99 ms | max ms |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    rows = list(report["routes"]) + ([report["total"]] if report["total"] else [])
    for route in rows:
        name = "**total**" if route["name"] == "Aggregated" else route["name"]
        lines.append(
            f"| {name} | {route['requests']} | {route['no_answer']} | {route['errors']} | "
            f"{route['requests_per_second']:.1f} | {_ms(route['p50_ms'])} | "
            f"{_ms(route['p95_ms'])} | {_ms(route['p99_ms'])} | {_ms(route['max_ms'])} |"
        )
    total = report["total"]
    if total:
        lines += [
            "",
            f"Errors: {total['errors']} of {total['requests']} attempts were answered with an "
            f"HTTP error; {total['no_answer']} got no answer at all (the connection closed or "
            "reset before any byte came back, or nothing within the client's timeout). "
            f"{report['retried']} failed attempts (503 or no answer) were sent again with the "
            "same event id, which the API makes safe; "
            f"{report['failed_for_good']} requests failed for good. Locust rounds percentiles "
            "to 2 significant digits.",
            "",
            "Allowed without failing the run: attempts without an answer that a retry answered. "
            "Any HTTP client can send a request on a kept-alive connection just as the server "
            "closes it for idleness (RFC 9112 §9.6), and the event id makes the retry safe. A "
            "request that no attempt got an answer for fails the run. `sdm serve` keeps idle "
            "connections for `SDM_KEEP_ALIVE_SECONDS` (75 s), longer than these users leave "
            "them idle, so against it none is expected.",
        ]
    for failure in report["failures"][:10]:
        lines.append(f"- {failure['occurrences']} x {failure['name']}: {failure['error']}")
    lines += ["", "![latency](latency.png)", "", "## Where the CPU goes", ""]
    cpu = report["cpu"]
    lines += [
        f"CPU time of each component during the load ({cpu['window_seconds']:.1f} s, "
        f"{cpu['requests']} requests):",
        "",
        "| component | processes | CPU s | share of one core | CPU s per 1000 requests |",
        "| --- | ---: | ---: | ---: | ---: |",
    ]
    labels = {"locust": "Locust (load generator)", "api": "API (sdm serve)", "redis": "Redis"}
    for name, entry in cpu["components"].items():
        if entry is None:
            lines.append(f"| {labels.get(name, name)} | n/a | n/a | n/a | n/a |")
            continue
        lines.append(
            f"| {labels.get(name, name)} | {entry['processes']} | {entry['cpu_seconds']:.2f} | "
            f"{100 * entry['share_of_one_core']:.0f}% | "
            f"{_f(entry['cpu_seconds_per_1000_requests'])} |"
        )
    if any(entry is None for entry in cpu["components"].values()):
        lines += [
            "",
            "n/a: not measured here (a service given by --host runs elsewhere; --redis-url lets "
            "the run read that Redis's own CPU counters).",
        ]
    if cpu.get("busiest"):
        share = 100 * cpu["busiest_share_of_its_cores"]
        lines += [
            "",
            f"Busiest: {labels.get(cpu['busiest'], cpu['busiest'])} at {share:.0f}% of its "
            "cores. Near 100% it is the bottleneck; if every component is well below, the "
            "offered load (users x visitors per second) is the limit, not the service.",
        ]
    if cpu.get("machine_busy_cores") is not None:
        lines += [
            "",
            f"The machine ({cpu['cpus']} CPUs) was busy {cpu['machine_busy_cores']:.2f} cores "
            f"on average, {cpu['other_busy_cores']:.2f} of them by processes outside this test: "
            "when that leaves no CPU free, latency grows for reasons outside the service.",
        ]
    lines += ["", "## Learning against the oracle", ""]
    refs = report["bandit_references"]
    bandits = {k: v for k, v in report["learning"].items() if k != SESSIONS}
    if bandits:
        lines += [
            "Bandits: per decision the exact expected reward of the chosen page and of the best "
            "page for that visitor (pseudo-regret, notes §2.1 Eq. 2). Over all visitors: the "
            f"oracle earns {refs['oracle']:.4f} per visitor, the best single page "
            f"{refs['best_single_page']:.4f} (the most a context-free policy can earn), a "
            f"uniform choice {refs['uniform']:.4f}.",
            "",
            "| policy | decisions | mean reward | oracle | uniform | % of oracle | "
            "cumulative regret | regret/decision first 20% | last 20% |",
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
        ]
        for key, f in bandits.items():
            rate = "n/a" if f["reward_rate"] is None else f"{100 * f['reward_rate']:.1f}%"
            lines.append(
                f"| {key} | {f['decisions']} | {_f(f['mean_reward'], 4)} | "
                f"{_f(f['oracle_reward'], 4)} | {_f(f['uniform_reward'], 4)} | {rate} | "
                f"{f['cumulative_regret']:.1f} | {_f(f['regret_per_decision_first'], 4)} | "
                f"{_f(f['regret_per_decision_last'], 4)} |"
            )
        lines += ["", "![regret](regret.png)", ""]
    if SESSIONS in report["learning"]:
        f = report["learning"][SESSIONS]
        lines += [
            "Sessions (Q-learning on the landing-page MDP, notes §3): the return of the sessions "
            "not marked at arrival to be abandoned, against the exact optimum "
            f"{f['optimum_return']:.3f}, the myopic policy {f['myopic_return']:.3f} and the "
            f"policy before learning (uniform) {f['uniform_return']:.3f}. Regret per session: "
            "sum of V*(s) - Q*(s, a) over its steps (performance difference). Greedy and "
            "behaviour values: exact returns of the server's learned Q-table at the end.",
            "",
            "| sessions | sampled | mean return | first third | last third | "
            "regret/session | learned greedy | behaviour (epsilon) | optimum | myopic |",
            "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
            f"| {f['sessions']} | {f['sampled_sessions']} | {_f(f['mean_return'])} | "
            f"{_f(f['mean_return_first_third'])} | {_f(f['mean_return_last_third'])} | "
            f"{_f(f['regret_per_session'])} | {_f(f['greedy_value'])} | "
            f"{_f(f['behaviour_value'])} | {f['optimum_return']:.3f} | "
            f"{f['myopic_return']:.3f} |",
            "",
            "![returns](returns.png)",
            "",
        ]
    lines += [
        f"## The check: no reward lost ({verdict})",
        "",
        "For every policy the server's counts must equal what the clients sent and were told; "
        "each cell is *clients / server* (a request that failed in transport widens the clients' "
        "side to a range). Per arm: the learned n and reward sum the clients predict, every "
        "decision learned once with its accepted reward or the default.",
        "",
        *check_table([Check(**{k: c[k] for k in CHECK_FIELDS}) for c in report["check"]]),
    ]
    for problem in report["problems"]:
        lines.append(f"\n**Problem:** {problem}")
    return "\n".join(lines) + "\n"


CHECK_FIELDS = ("policy", "quantity", "low", "high", "server")


def _group(quantity: str) -> str:
    """``learned n[page-0]`` -> ``learned n per arm``: per-arm checks share one row."""
    name, bracket, _ = quantity.partition("[")
    return f"{name} per arm" if bracket else quantity


def check_table(checks: list[Check]) -> list[str]:
    """The check as a markdown table: one row per quantity, one column per policy."""
    policies = list(dict.fromkeys(check.policy for check in checks))
    rows = list(dict.fromkeys(_group(check.quantity) for check in checks))
    lines = [
        "| quantity | " + " | ".join(policies) + " |",
        "| --- |" + " ---: |" * len(policies),
    ]
    for row in rows:
        cells = []
        for policy in policies:
            members = [c for c in checks if c.policy == policy and _group(c.quantity) == row]
            if not members:
                cells.append("")
            elif row.endswith(" per arm"):
                wrong = [c for c in members if not c.ok]
                cells.append(
                    f"{len(members)} arms equal"
                    if not wrong
                    else "**FAIL** "
                    + "; ".join(f"{c.quantity}: {c.expected} / {_g(c.server)}" for c in wrong)
                )
            else:
                c = members[0]
                text = f"{c.expected} / {_g(c.server)}"
                cells.append(text if c.ok else f"**{text} FAIL**")
        lines.append(f"| {row} | " + " | ".join(cells) + " |")
    return lines


# -- plots ------------------------------------------------------------------------------------


def _figure(rows: int = 1, size: tuple[float, float] = (9.0, 5.0)) -> tuple[Figure, Any]:
    figure = Figure(figsize=size, dpi=100, layout="constrained")
    FigureCanvasAgg(figure)
    return figure, figure.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]


def plot_latency(history: dict[str, History], path: Path) -> Path:
    """p50 and p95 latency of every route over time (Locust's 10-second window)."""
    figure, (top, bottom) = _figure(2, (9.0, 7.0))
    names = sorted(name for name in history if name != "Aggregated")
    t0 = min((series.t[0] for series in history.values() if series.t), default=0.0)
    for name in names:
        series = history[name]
        t = np.asarray(series.t) - t0
        # Locust writes 0 for the window's percentiles before it holds any request.
        started = np.asarray(series.requests_per_second) > 0
        for axes, values in ((top, series.p50_ms), (bottom, series.p95_ms)):
            y = np.array([np.nan if v is None else v for v in values], dtype=float)
            y[~started] = np.nan
            axes.plot(t, y, label=name, linewidth=1.2)
    top.set_title("Latency per route over time (Locust, last 10 s window)")
    top.set_ylabel("p50 (ms)")
    bottom.set_ylabel("p95 (ms)")
    bottom.set_xlabel("seconds since start")
    for axes in (top, bottom):
        axes.set_ylim(bottom=0)
        axes.grid(alpha=0.3)
    if names:
        top.legend(loc="upper left", fontsize="small", ncol=2)
    figure.savefig(path, format="png")
    return path


def plot_regret(tallies: dict[str, PolicyTally], t0: float, path: Path) -> Path:
    """Cumulative pseudo-regret of every bandit policy over time, with a uniform choice's."""
    figure, (axes,) = _figure()
    for key, tally in tallies.items():
        if key == SESSIONS or not tally.series["t"]:
            continue
        s = {name: np.asarray(column, dtype=float) for name, column in tally.series.items()}
        t = s["t"] - t0
        (line,) = axes.plot(t, np.cumsum(s["best"] - s["chosen"]), label=key, linewidth=1.5)
        axes.plot(
            t,
            np.cumsum(s["best"] - s["uniform"]),
            color=line.get_color(),
            linestyle=":",
            linewidth=1.0,
            label=f"uniform on {key}'s visitors",
        )
    axes.set_title("Cumulative regret against the oracle (exact expected rewards)")
    axes.set_xlabel("seconds since start")
    axes.set_ylabel("cumulative pseudo-regret")
    axes.set_ylim(bottom=0)
    axes.grid(alpha=0.3)
    if axes.lines:
        axes.legend(loc="upper left", fontsize="small")
    figure.savefig(path, format="png")
    return path


def plot_returns(
    tally: PolicyTally | None, t0: float, figures: dict[str, Any] | None, path: Path
) -> Path:
    """Moving-average session return over time, with the optimum, myopic and uniform returns."""
    figure, (axes,) = _figure()
    if tally is not None and figures is not None:
        s = {name: np.asarray(column, dtype=float) for name, column in tally.series.items()}
        sampled = (s["sample"] > 0) & (s["done"] > 0)
        t, returns = s["t"][sampled] - t0, s["return"][sampled]
        if returns.size:
            window = max(1, min(RETURN_WINDOW, returns.size // 5))
            average = np.convolve(returns, np.ones(window) / window, mode="valid")
            axes.plot(t[window - 1 :], average, label=f"qlearning ({window}-session average)")
            running = np.cumsum(returns) / np.arange(1, returns.size + 1)
            axes.plot(t, running, color="black", linewidth=1.2, label="qlearning (mean so far)")
        for label, key, style in (
            ("optimum", "optimum_return", "--"),
            ("myopic", "myopic_return", "-."),
            ("uniform (before learning)", "uniform_return", ":"),
        ):
            axes.axhline(figures[key], color="gray", linestyle=style, label=label, linewidth=1)
        if figures.get("greedy_value") is not None:
            axes.axhline(
                figures["greedy_value"],
                color="green",
                linestyle="--",
                linewidth=1,
                label="learned greedy policy (exact)",
            )
        axes.legend(loc="best", fontsize="small")
    axes.set_title("Session return over time (landing-page MDP)")
    axes.set_xlabel("seconds since start")
    axes.set_ylabel("return per session")
    axes.grid(alpha=0.3)
    figure.savefig(path, format="png")
    return path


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
