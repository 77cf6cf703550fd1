"""``report.md``: the report's figures to read, with its plots and the check's table."""

from __future__ import annotations

from typing import Any

from loadtests.check import Check, short
from loadtests.scenario import SESSIONS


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
                    + "; ".join(f"{c.quantity}: {c.expected} / {short(c.server)}" for c in wrong)
                )
            else:
                c = members[0]
                text = f"{c.expected} / {short(c.server)}"
                cells.append(text if c.ok else f"**{text} FAIL**")
        lines.append(f"| {row} | " + " | ".join(cells) + " |")
    return lines
